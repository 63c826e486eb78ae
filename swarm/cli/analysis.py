"""`swarm experiment` and `swarm bench`: the paper's experiments, and what the system costs."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from swarm.cli.common import SwarmError, cli, number_list
from swarm.cli.view_options import views_options
from swarm.core.settings import MAX_ROBOTS


@cli.command()
@click.option("--core", "core_only", is_flag=True, help="Only the core timings (in-process).")
@click.option("--system", "system_only", is_flag=True, help="Only the system runs.")
@click.option("--faults", "faults_only", is_flag=True,
              help="Only the fault table: one `swarm run` per fault scenario (a kill and "
                   "restart of an agent, the world, the recorder, the router; a freeze).")
@click.option("--write", "write_path", type=click.Path(exists=True, dir_okay=False,
                                                       path_type=Path), default=None,
              help="With --faults: put the table in this file (docs/design.md) between "
                   "its marker lines.")
@click.option("--robots", default=None,
              help="Robot counts of the system runs, comma-separated [1,3,5,10,20]; "
                   "--faults: one count, at least 2 [3].")
@click.option("--iterations", type=click.IntRange(1), default=None,
              help="Ticks per system run [1000; --faults: 400].")
@click.option("--repeat", type=click.IntRange(1), default=200, show_default=True,
              help="Repetitions per core timing.")
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Directory for the system or fault runs [runs/bench-<time>].")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Write every figure to this JSON file.")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="Give up a system run after this many wall seconds.")
@click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Zenoh JSON5 config for every process of the system runs.")
def bench(core_only, system_only, faults_only, write_path, robots, iterations, repeat, seed,
          out, json_path, timeout, zenoh_config) -> None:
    """Time the core per robot-tick and the whole system per robot count, against targets;
    or, with --faults, measure the fault table of docs/design.md.

    Without --core, --system or --faults, the first two. Prints tables, the verdict of
    each target among them; --json writes every figure. A robot count that the default
    world's start region cannot hold runs on `empty`.

    \b
    Examples:
      swarm bench --core
      swarm bench --system --robots 5,20,100 --iterations 300
      swarm bench --faults --write docs/design.md
    """
    from swarm.analysis import bench as benchmark

    if write_path is not None and not faults_only:
        raise click.UsageError("--write goes with --faults (it rewrites the fault table)")
    if faults_only and (core_only or system_only):
        raise click.UsageError("--faults runs alone, without --core or --system")
    try:
        counts = tuple(int(n) for n in robots.split(",") if n.strip()) if robots else (
            (benchmark.FAULT_ROBOTS,) if faults_only else benchmark.DEFAULT_ROBOTS)
    except ValueError:
        raise SwarmError(f"--robots: {robots!r} is not a comma-separated list of counts") from None
    if not counts or min(counts) < 1 or max(counts) > MAX_ROBOTS:
        raise SwarmError(f"--robots: counts must be 1..{MAX_ROBOTS}, got {robots!r}")
    if faults_only and (len(counts) != 1 or counts[0] < 2):
        raise SwarmError(f"--robots: --faults takes one count of at least 2, got {robots!r}")
    if write_path is not None:
        try:
            benchmark.table_span(write_path.read_text(), write_path)
        except benchmark.FaultTableError as exc:
            raise SwarmError(f"--write: {exc}") from None
    if faults_only:
        sys.exit(benchmark.faults_main(robots=counts[0], iterations=iterations
                                       or benchmark.FAULT_ITERATIONS, seed=seed, out=out,
                                       write=write_path, json_path=json_path,
                                       timeout=timeout))
    sys.exit(benchmark.main(core=core_only or not system_only,
                            system=system_only or not core_only, robots=counts,
                            iterations=iterations or 1000, repeat=repeat, seed=seed, out=out,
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
                                            "faults", "surveillance", "calibrate"]))
@click.option("--trials", type=click.IntRange(1), default=None,
              help="Trials per condition (the maps suite runs one) [10; surveillance: 3; "
                   "calibrate: 4 per reading in its final stage].")
@click.option("--iterations", type=click.IntRange(1), default=None,
              help="Ticks per run [1000; surveillance: 5000].")
@click.option("--jobs", type=click.IntRange(1), default=None,
              help="Runs at once (each is several processes) [the CPUs this process may use].")
@click.option("--cluster", default=None, metavar="local|ssh:INVENTORY|tcp://HOST:PORT",
              help="Run the trials as tasks of a Dask cluster instead of --jobs: a local one "
                   "(a worker per core), one started over SSH on an inventory's hosts "
                   "(docs/deploy.md), or a running scheduler's.")
@click.option("--world", default=None, help="Use this world in every suite [the paper's].")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Any setting for every run (`seed` is the suite's base seed); repeatable.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output directory; finished runs in it are reused [runs/experiment-SUITE].")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="Wall seconds before one run counts as failed [scaled to its size].")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@views_options("none", every=False, help_text=(
    "Each trial's Foxglove topics: light, full or none (`swarm run --help` says what they "
    "hold); with none, trials keep the wire channels only (all the tables read, in smaller "
    "files; `swarm log views` adds the topics to one trial's log)."))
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
@click.option("--readings", default=None, metavar="FILE.toml|K=V,K=V;K=V...",
              help="calibrate: the readings to score, a TOML file of [[reading]] tables "
                   "(name, set) or ';'-separated sets of settings [a screen of each open "
                   "choice, then the best combinations].")
@click.option("--screen-trials", type=click.IntRange(1), default=2, show_default=True,
              help="calibrate: trials per reading in the first stage (one choice at a time).")
@click.option("--plan", "plan_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="calibrate: a TOML plan committed before the run (readings, "
              "worlds, trials, score, claims, choice rule; docs/results/calibrate/plan.toml).")
@click.option("--report-only", is_flag=True,
              help="Rebuild OUT/report.md from OUT/trials.csv (calibrate: calibration.json) "
                   "without running anything.")
def experiment(suite, trials, iterations, jobs, cluster, world, overrides, out, timeout, quiet,
               views, zygote, robot_counts, radii, radius_robots, map_robots, fig11_robots,
               fault_robots, kills, kill_at, restart_at, readings, screen_trials, plan_file,
               report_only) -> None:
    """Run the paper's experiments and write OUT/report.md beside the paper's numbers.

    SUITE: strategy (Table 2, Figures 9-10), integration (Tables 3-8), radius (Table 9),
    maps (Figures 5, 7, 8, 11) or all of those; or faults, beside them: how coverage
    degrades when robots die (rooms1, 5 robots, IAS-SS with integration; none, 1 or 2
    robots killed at 50 % of the run, with and without a restart at 70 %; their
    robots drawn from each trial's seed); or surveillance, beside them too: SE and SI of
    IAS-SS, uniform and frontier over a long run (rooms1, 3 robots, integration on);
    the strategy suite runs frontier too. Every trial is a real `swarm run`; trial i of
    every condition has the seed derived from (base seed, i). Writes OUT/trials.csv,
    OUT/stats.json and PNGs; exit code 1 if a trial failed twice.

    calibrate scores readings of the paper's open choices (settings such as dt,
    read_point, steering) by their gap to Tables 2-9 and the claims that hold, and
    chooses one reading for every suite: OUT/report.md, OUT/gaps.png,
    OUT/calibration.json.

    \b
    Examples:
      swarm experiment integration --trials 3
      swarm experiment faults
      swarm experiment faults --kill-at 30%,50%,70% --restart-at none
      swarm experiment faults --world rooms2 --robots 3,5
      swarm experiment surveillance
      swarm experiment calibrate --readings "dt=0.15;steering=rate,turn_profile=arc"
    """
    from swarm.analysis import experiment as exp
    from swarm.analysis.experiment.plan import SURVEILLANCE_SCALE

    if report_only:
        _report_only(suite, out or Path("runs") / f"experiment-{suite}")
        return
    if suite == "surveillance":
        trials = trials or SURVEILLANCE_SCALE[0]
    if iterations is None:
        iterations = SURVEILLANCE_SCALE[1] if suite == "surveillance" else 1000
    if cluster is not None and jobs is not None:
        raise SwarmError("--jobs and --cluster: not both (a cluster runs a trial per worker)")
    if cluster is not None and suite == "calibrate":
        raise SwarmError("--cluster: the suites' (calibrate runs its readings with --jobs)")
    if jobs is None:
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
            (os.cpu_count() or 1)
    if suite == "calibrate":
        _calibrate(trials or 4, screen_trials, iterations, readings, overrides, world, out,
                   jobs, quiet, plan_file)
        return
    if plan_file is not None:
        raise SwarmError("--plan is calibrate's")
    if readings is not None:
        raise SwarmError("--readings is calibrate's; the suites run one reading, set with "
                         "--set")
    trials = trials or 10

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
    try:
        result = exp.run_experiment(suite, scale=exp.Scale(**changes), world=world,
                                    overrides=list(overrides), out=out, jobs=jobs,
                                    timeout=timeout, progress=not quiet, echo=click.echo,
                                    views=views, zygote=zygote, cluster=cluster)
    except exp.ExperimentError as exc:
        raise SwarmError(str(exc)) from None
    except exp.Interrupted:
        click.echo("interrupted; finished runs are kept: the same command resumes", err=True)
        sys.exit(130)
    sys.exit(1 if result.failed else 0)


def _report_only(suite, out) -> None:
    from swarm.analysis.experiment import ExperimentError, calibrate
    from swarm.analysis.experiment import suite as whole

    try:
        (calibrate.rebuild_report if suite == "calibrate" else
         lambda o, echo: whole.rebuild_report(suite, o, echo))(out, echo=click.echo)
    except ExperimentError as exc:
        raise SwarmError(str(exc)) from None


def _calibrate(trials, screen_trials, iterations, readings, overrides, world, out, jobs,
               quiet, plan_file=None) -> None:
    from swarm.analysis.experiment import ExperimentError, Interrupted, calplan, planned
    from swarm.analysis.experiment import calibrate as cal

    if overrides or world:
        raise SwarmError("calibrate runs the paper's worlds with each reading's settings: "
                         "give the settings to compare with --readings, not --set or --world")
    try:
        if plan_file is not None:
            if readings is not None:
                raise ExperimentError("--plan and --readings: not both (a plan has its "
                                      "readings)")
            planned.run_plan(calplan.load_plan(plan_file), out=out or Path("runs") /
                             f"calibrate-{plan_file.stem}", jobs=jobs, progress=not quiet,
                             echo=click.echo)
            return
        chosen = None if readings is None else cal.parse_readings(readings)
        cal.calibrate(out=out or Path("runs") / "experiment-calibrate", trials=trials,
                      screen_trials=screen_trials, iterations=iterations, readings=chosen,
                      jobs=jobs, progress=not quiet, echo=click.echo)
    except ExperimentError as exc:
        raise SwarmError(str(exc)) from None
    except Interrupted:
        click.echo("interrupted; finished runs are kept: the same command resumes", err=True)
        sys.exit(130)
