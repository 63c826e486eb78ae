"""`swarm experiment` and `swarm bench`: the paper's experiments, and what the system costs."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from swarm.cli.common import SwarmError, cli, number_list
from swarm.core.settings import MAX_ROBOTS


@cli.command()
@click.option("--core", "core_only", is_flag=True, help="Only the core timings (in-process).")
@click.option("--system", "system_only", is_flag=True, help="Only the system runs.")
@click.option("--robots", default="1,3,5,10,20", show_default=True,
              help="Robot counts of the system runs, comma-separated.")
@click.option("--iterations", type=click.IntRange(1), default=1000, show_default=True,
              help="Ticks per system run.")
@click.option("--repeat", type=click.IntRange(1), default=200, show_default=True,
              help="Repetitions per core timing.")
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Directory for the system runs [runs/bench-<time>].")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Write every figure to this JSON file.")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="Give up a system run after this many wall seconds.")
@click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Zenoh JSON5 config for every process of the system runs.")
def bench(core_only, system_only, robots, iterations, repeat, seed, out, json_path,
          timeout, zenoh_config) -> None:
    """Time the core per robot-tick and the whole system per robot count, against targets.

    Without --core or --system, both. Prints tables; --json writes every figure.
    """
    from swarm.analysis import bench as benchmark

    try:
        counts = tuple(int(n) for n in robots.split(",") if n.strip())
    except ValueError:
        raise SwarmError(f"--robots: {robots!r} is not a comma-separated list of counts") from None
    if not counts or min(counts) < 1 or max(counts) > MAX_ROBOTS:
        raise SwarmError(f"--robots: counts must be 1..{MAX_ROBOTS}, got {robots!r}")
    sys.exit(benchmark.main(core=core_only or not system_only,
                            system=system_only or not core_only, robots=counts,
                            iterations=iterations, repeat=repeat, seed=seed, out=out,
                            json_path=json_path, timeout=timeout,
                            zenoh_config=zenoh_config))


def _when_list(name: str, text: str | None) -> tuple[str, ...] | None:
    """Comma-separated ticks or percentages (`30%,50%` or `300`), checked by the suite's
    plan against --iterations."""
    if text is None:
        return None
    values = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [v for v in values if not (v.rstrip("%").replace(".", "", 1).isdigit())]
    if not values or bad:
        raise SwarmError(f"{name}: {text!r} is not a comma-separated list of ticks or "
                         "percentages like 50%")
    return values


@cli.command()
@click.argument("suite", type=click.Choice(["strategy", "integration", "radius", "maps", "all",
                                            "faults"]))
@click.option("--trials", type=click.IntRange(1), default=10, show_default=True,
              help="Trials per condition (the maps suite runs one).")
@click.option("--iterations", type=click.IntRange(1), default=1000, show_default=True,
              help="Ticks per run.")
@click.option("--jobs", type=click.IntRange(1), default=None,
              help="Runs at once (each is several processes) [the CPUs this process may use].")
@click.option("--world", default=None, help="Use this world in every suite [the paper's].")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Any setting for every run (`seed` is the suite's base seed); repeatable.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output directory; finished runs in it are reused [runs/experiment-SUITE].")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="Wall seconds before one run counts as failed [scaled to its size].")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option("--views/--no-views", default=False, show_default=True,
              help="Log each trial's Foxglove topics too; without, trials keep the wire "
                   "channels only (all the tables read, in smaller files; `swarm log views` "
                   "adds the topics to one trial's log).")
@click.option("--zygote/--no-zygote", default=True, show_default=True,
              help="Fork every trial's processes from one interpreter that has loaded "
                   "their modules, instead of starting a fresh interpreter for each: the "
                   "same runs and figures, for less CPU per process started.")
@click.option("--robot-counts", default=None, hidden=True, help="integration suite counts")
@click.option("--radii", default=None, hidden=True, help="radius suite radii [m]")
@click.option("--radius-robots", type=click.IntRange(1, MAX_ROBOTS), default=None, hidden=True)
@click.option("--map-robots", type=click.IntRange(1, MAX_ROBOTS), default=None, hidden=True)
@click.option("--fig11-robots", type=click.IntRange(1, MAX_ROBOTS), default=None, hidden=True)
@click.option("--robots", "fault_robots", default=None, metavar="N[,N...]",
              help="faults suite: robot counts [5].")
@click.option("--kills", default=None, metavar="K[,K...]",
              help="faults suite: how many robots die, beside the no-fault condition [1,2].")
@click.option("--kill-at", default=None, metavar="T[,T...]",
              help="faults suite: when they die, ticks or percentages of the run [50%]; "
                   "several also plot retention against the tick of death.")
@click.option("--restart-at", default=None, metavar="T|none",
              help="faults suite: every kill condition again with the killed robots "
                   "restarted at T (where T comes after the kill), or none [70%].")
def experiment(suite, trials, iterations, jobs, world, overrides, out, timeout, quiet, views,
               zygote, robot_counts, radii, radius_robots, map_robots, fig11_robots,
               fault_robots, kills, kill_at, restart_at) -> None:
    """Run the paper's experiments and write OUT/report.md beside the paper's numbers.

    SUITE: strategy (Table 2, Figures 9-10), integration (Tables 3-8), radius (Table 9),
    maps (Figures 5, 7, 8, 11) or all of those; or faults, beside them: how coverage
    degrades when robots die (rooms1, 5 robots, IAS-SS with integration; none, 1 or 2
    robots killed at 50 % of the run, with and without a restart at 70 %; their
    robots drawn from each trial's seed). Every trial is a real `swarm run`; trial i of
    every condition has the seed derived from (base seed, i). Writes OUT/trials.csv,
    OUT/stats.json and PNGs; exit code 1 if a trial failed twice.

    \b
    Examples:
      swarm experiment integration --trials 3
      swarm experiment faults
      swarm experiment faults --kill-at 30%,50%,70% --restart-at none
      swarm experiment faults --world rooms2 --robots 3,5
    """
    from swarm.analysis import experiment as exp

    changes = {k: v for k, v in {
        "trials": trials, "iterations": iterations,
        "robot_counts": number_list("--robot-counts", robot_counts, top=MAX_ROBOTS),
        "radii": number_list("--radii", radii, float), "radius_robots": radius_robots,
        "map_robots": map_robots, "fig11_robots": fig11_robots,
        "fault_robots": number_list("--robots", fault_robots, top=MAX_ROBOTS),
        "kills": number_list("--kills", kills),
        "kill_at": _when_list("--kill-at", kill_at),
        "restart_at": (None if restart_at is None else
                       "" if restart_at.strip().lower() == "none" else
                       (_when_list("--restart-at", restart_at) or ("",))[0])
    }.items() if v is not None}
    if suite != "faults" and any(x is not None for x in (fault_robots, kills, kill_at,
                                                          restart_at)):
        raise SwarmError("--robots, --kills, --kill-at and --restart-at are the faults "
                         "suite's; the other suites fix their robot counts")
    if jobs is None:
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
            (os.cpu_count() or 1)
    try:
        result = exp.run_experiment(suite, scale=exp.Scale(**changes), world=world,
                                    overrides=list(overrides), out=out, jobs=jobs,
                                    timeout=timeout, progress=not quiet, echo=click.echo,
                                    views=views, zygote=zygote)
    except exp.ExperimentError as exc:
        raise SwarmError(str(exc)) from None
    except exp.Interrupted:
        click.echo("interrupted; finished runs are kept: the same command resumes", err=True)
        sys.exit(130)
    sys.exit(1 if result.failed else 0)
