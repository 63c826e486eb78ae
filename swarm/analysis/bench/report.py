"""The printed tables of the system runs: the story per robot count (tick rate, the
harness's CPU and the share of it in merge ticks, cpu_ratio, recorder, agent memory) with
the verdicts beside it, then the detail (wall and CPU split per process)."""

from __future__ import annotations

import os
from typing import Any

from swarm.analysis.bench.tables import figure_text, text_table
from swarm.analysis.bench.targets import BENCH_DT


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.0f} %"


def story_table(rows: list[dict[str, Any]]) -> str:
    """Per robot count: the figures the targets are judged on."""
    body = []
    for r in rows:
        h = r.get("harness") or {}
        rss = (f"{figure_text(r.get('agent_peak_rss_mb_median'), '.0f')} / "
               f"{figure_text(r.get('agent_peak_rss_mb'), '.0f')}")
        merge = (f"{_pct(h.get('merge_cpu_share'))} ({h['merge_ticks']} ticks)"
                 if h.get("merge_ticks") is not None else "n/a")
        body.append([str(r["robots"]), str(r.get("world", "n/a")), str(r["ticks"]),
                     figure_text(r["ticks_per_s"], ".2f"),
                     figure_text(r.get("harness_cpu_ms_per_tick"), ".2f"),
                     figure_text(h.get("cpu_s"), ".1f"), merge,
                     figure_text(r.get("cpu_ratio"), ".2f"),
                     figure_text(r.get("cpu_ratio_no_recorder"), ".2f"),
                     figure_text(r.get("recorder_cpu_ms_per_tick"), ".2f"), rss])
    return "\n".join([
        "per robot count: ticks/s over the tick loop; the harness's CPU per tick, in all, "
        "and its share in the ticks where some robot merged a share; cpu_ratio = the "
        "system's CPU per tick / the harness's; recorder CPU per tick [ms]; agent peak RSS "
        "(VmHWM) median / max [MB]",
        text_table(["robots", "world", "ticks", "ticks/s", "harness ms/tick", "harness s",
                    "in merge ticks", "cpu_ratio", "without recorder", "recorder ms/tick",
                    "agent RSS MB"], body)])


def system_table(rows: list[dict[str, Any]]) -> str:
    main = [[str(r["robots"]), str(r["ticks"]), figure_text(r["loop_wall_s"]),
             figure_text(r["total_wall_s"]), figure_text(r["s_per_1000_ticks"]),
             figure_text(r["ticks_per_s"]), figure_text(r["shares_pct"]),
             figure_text(r.get("share_kbit_s_per_robot")),
             *(figure_text(r[k], ".0f") for k in ("agent_peak_rss_mb", "agent_peak_anon_mb",
                                                  "world_peak_rss_mb")),
             str(r["exit_code"])] for r in rows]
    split = [[str(r["robots"]), *(figure_text(r[k], ".2f") for k in (
        "world_step_ms_per_tick", "world_wait_ms_per_tick", "agent_work_ms_per_tick",
        "agent_wait_ms_per_tick", "agent_cpu_ms_per_tick", "world_cpu_ms_per_tick",
        "recorder_cpu_ms_per_tick", "router_cpu_ms_per_tick", "cores_busy"))] for r in rows]
    ratio = [[str(r["robots"]), *(figure_text(r.get(k), ".2f") for k in (
        "system_cpu_ms_per_tick", "harness_cpu_ms_per_tick", "cpu_ratio",
        "cpu_ratio_no_recorder"))] for r in rows]
    return "\n".join([
        f"system (swarm run, {os.cpu_count()} CPUs; loop = ticks / the rate at which "
        "world/truth arrives; total = the launcher's, incl. start-up, shutdown, summary; "
        "share kbit/s = bits sent in shares per robot per simulated second, dt = "
        f"{BENCH_DT:g} s; RSS = peak VmHWM, which counts mapped Zenoh shared memory; anon = "
        "largest RssAnon polled)",
        text_table(["robots", "ticks", "loop s", "total s", "s/1000 ticks", "ticks/s",
                    "shares/full %", "share kbit/s", "agent RSS MB", "agent anon MB", "world RSS MB", "exit"],
                   main),
        "",
        "per tick [ms]: wall split from the processes' counters (world end event "
        "step_us/wait_us; agent status timing.work_us/wait_us, mean over agents) and CPU "
        "from /proc over the tick loop (agent: mean per agent)",
        text_table(["robots", "world step", "world wait", "agent work", "agent wait",
                    "CPU agent", "CPU world", "CPU recorder", "CPU router", "cores busy"],
                   split),
        "",
        "CPU per tick [ms]: the whole system (agents, world, recorder, router) against the "
        "in-process harness on the same settings (no Zenoh, no log); cpu_ratio = system / "
        "harness",
        text_table(["robots", "CPU system", "CPU harness", "cpu_ratio", "without recorder"],
                   ratio),
    ])
