"""The calibration's report.md and its figure: the gap per table against each reading."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.report.calibration import (
    CLAIMS,
    RULES,
    TABLES,
    by_tables,
    choose,
    score_of,
)
from swarm.analysis.report.claims import markdown_table, plural
from swarm.analysis.report.plots import new_figure

GAP_TARGET = 0.05  # mean absolute gap to the paper over every cell that counts as a match
TABLES_TARGET = 0.06  # the mean of the eight tables' gaps a plan scored by tables aims for


def _g(g: float | None, se: float | None = None) -> str:
    if g is None:
        return "-"
    return f"{g:.3f}" + ("" if se is None else f" ± {se:.3f}")


def plot_gaps(readings: dict[str, Any], path: Path, tables: bool = False) -> Path:
    """Grouped bars: per table (and over every cell, or the mean of the tables with
    `tables`) the gap of each reading, ± 1 SE."""
    names = list(readings)
    groups = [*TABLES, "all"]
    fig = new_figure(max(8.0, 1.1 * len(groups) + 0.25 * len(names) * len(groups) / 2), 4.8)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(names))
    x = np.arange(len(groups))
    for i, n in enumerate(names):
        r = readings[n]
        g = [r["per_table"][t]["gap"] for t in TABLES] + [_tables_mean(r) if tables
                                                         else r["gap"]]
        s = [r["per_table"][t]["se"] for t in TABLES] + [None if tables else r["se"]]
        ax.bar(x + (i - (len(names) - 1) / 2) * width,
               [np.nan if v is None else v for v in g], width,
               yerr=[0.0 if v is None else v for v in s], capsize=2, label=n)
    target = TABLES_TARGET if tables else GAP_TARGET
    ax.axhline(target, color="black", linestyle=":", linewidth=1,
               label=f"target {target:g}" + (" (mean of tables)" if tables else ""))
    ax.set_xticks(x, [f"Table {t}" for t in TABLES] + ["mean of tables" if tables
                                                       else "all cells"], fontsize=8)
    ax.set_ylabel("mean |ours - paper|")
    ax.set_title("gap to the paper per table, by reading (± 1 standard error)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    return path


TABLE2_CELLS = 2  # IAS-SS and uniform


def _without_table2(r: dict[str, Any]) -> float | None:
    g2 = r["per_table"]["2"]["gap"]
    if r["gap"] is None or g2 is None or r["cells"] <= TABLE2_CELLS:
        return None
    return (r["gap"] * r["cells"] - g2 * TABLE2_CELLS) / (r["cells"] - TABLE2_CELLS)


def _tables_mean(r: dict[str, Any]) -> float | None:
    gs = [r["per_table"][t]["gap"] for t in TABLES]
    return None if None in gs else float(np.mean(gs))


def _boot(r: dict[str, Any], key: str) -> float | None:
    """The trial bootstrap's standard error of one gap figure, when the reading has one."""
    return ((r.get("bootstrap") or {}).get(key) or {}).get("se")


def _rows(readings: dict[str, Any], claims: tuple[str, ...] = CLAIMS) -> list[list[str]]:
    rows = []
    for n, r in readings.items():
        boot = "bootstrap" in r
        rows.append([n, ", ".join([*(f"`{s}`" for s in r["sets"]),
                                   *(f"{k} in `{w}`" for k, w in r.get("worlds", {}).items())])
                     or "(defaults)",
                     str(r["trials"]),
                     _g(r["gap"], _boot(r, "cells") if boot else r["se"]),
                     _g(_without_table2(r), _boot(r, "cells without Table 2")),
                     _g(_tables_mean(r), _boot(r, "tables")),
                     *[_g(r["per_table"][t]["gap"]) for t in TABLES],
                     f"{sum(r['claims'][c] is True for c in claims)} of {len(claims)}"])
    return rows


def _claims_rows(readings: dict[str, Any]) -> list[list[str]]:
    mark = {True: "holds", False: "fails", None: "undecided"}

    def cell(r: dict[str, Any], c: str) -> str:
        if r["claims"][c] is False and (r.get("directions") or {}).get(c):
            return "right way, p >= 0.05"
        return mark[r["claims"][c]]

    return [[n, *[cell(r, c) for c in CLAIMS]] for n, r in readings.items()]


def _tradeoffs(readings: dict[str, Any], baseline: str) -> list[str]:
    """For each reading, the tables it brings closer to the paper than today and those it
    takes farther, by more than two standard errors of the difference."""
    base = readings[baseline]["per_table"]
    lines = []
    for n, r in readings.items():
        if n == baseline:
            continue
        closer, farther = [], []
        for t in TABLES:
            a, b = r["per_table"][t], base[t]
            if a["gap"] is None or b["gap"] is None:
                continue
            d = a["gap"] - b["gap"]
            noise = 2 * float(np.hypot(a["se"] or 0.0, b["se"] or 0.0))
            if d < -noise:
                closer.append(f"{t} ({d:+.3f})")
            elif d > noise:
                farther.append(f"{t} ({d:+.3f})")
        lines.append(f"- `{n}`: closer on Tables {', '.join(closer) or 'none'}; farther on "
                     f"Tables {', '.join(farther) or 'none'}.")
    return lines


# a calibration run before plans were committed: the commits that changed its choice rule
# after its first result and then made that result the default (`git show` tells the rest)
UNPLANNED_RULE_CHANGE = ("dcfc792", "95b3a66")


def _claims(result: dict[str, Any]) -> tuple[str, ...]:
    """The claims the choice keeps: the plan's, or without a plan every claim."""
    return tuple((result.get("plan") or {}).get("claims") or CLAIMS)


def rule_outcomes(result: dict[str, Any], bootstrap: bool = False
                  ) -> dict[str, tuple[str, str]]:
    """The reading each choice rule picks from the scores of `result` (calibration.json);
    with `bootstrap`, the tie margin takes the trial bootstrap's errors (every reading must
    have them) instead of those that treat the cells as independent."""
    readings = {n: r for n, r in result["readings"].items() if not r.get("family")}
    tables = result.get("score") == "tables"
    scores = {n: by_tables(score_of(r)) if tables else score_of(r)
              for n, r in readings.items()}
    if bootstrap:
        scores = {n: dataclasses.replace(s, se=_boot(readings[n], "tables" if tables
                                                     else "cells"))
                  for n, s in scores.items()}
    changes = {n: len(r["sets"]) + len(r.get("worlds", {})) for n, r in readings.items()}
    measure = "mean of the tables' gaps" if tables else "gap"
    return {rule: choose(scores, changes, result["baseline"], rule, _claims(result), measure)
            for rule in RULES}


CLAIM_TABLES = {"strategy": "Table 2", "integration ias-ss": "Table 8",
                "integration uniform": "Table 5", "growth": "Tables 3 and 6",
                "radius decay": "Table 9"}


def _unplanned_history(result: dict[str, Any]) -> str:
    """How the unplanned calibration's rule changed and what either rule picks from its
    scores (`result` is its calibration.json)."""
    change, default = UNPLANNED_RULE_CHANGE
    picks = rule_outcomes(result)
    held, loose = picks["claims-hold"][0], picks["effects-point"][0]
    base, pick = result["readings"][result["baseline"]], result["readings"][loose]
    lost = [c for c in CLAIMS if base["claims"][c] is True and pick["claims"][c] is not True]
    return (f"commit {change} replaced `claims-hold`, under which `{loose}` loses the claims "
            "of " + " and ".join(f"{CLAIM_TABLES[c]} ({c})" for c in lost)
            + f" (short of p < 0.05 at {plural(result['trials'], 'trial')}) and `{held}` "
            f"stays, by `effects-point`, which picks `{loose}`; commit {default} made "
            f"`{loose}` the default. At a few trials an effect that is not there points the "
            "paper's way about half the time, so `effects-point` rules out little.")


def _rule_lines(result: dict[str, Any], earlier: dict[str, Any] | None = None) -> list[str]:
    """The rule the choice was made under, what every rule picks, and where the rule came
    from: a plan committed before the run, or, without one, the commits that changed it
    (`earlier`: the unplanned calibration whose pick the defaults of a plan's run hold)."""
    rule = result.get("rule", "effects-point")
    lines = ["## The choice rule", "", f"Chosen under `{rule}`: {RULES[rule]}. What each rule "
             "picks from the same scores:", ""]
    lines += markdown_table(["rule", "chosen", "why"],
                            [[f"`{r}`", f"`{c}`", why] for r, (c, why)
                             in rule_outcomes(result).items()])
    plans = result.get("plans") or []
    if not plans and "rule" not in result:  # the calibration from before the rule was kept
        lines += ["", "No plan was committed before this calibration ran, and its rule changed "
                  "after its first result: " + _unplanned_history(result) + " Both outcomes "
                  "above are recomputed from calibration.json (this calibration's runs and "
                  "trials.csv were not committed); later calibrations run from a committed "
                  "plan (`--plan`)."]
    elif not plans:
        lines += ["", f"No plan was committed before this calibration ran: its rule is the "
                  f"code's, `{rule}`. A calibration whose choice is to count runs from a plan "
                  "committed before it (`--plan`)."]
    else:
        lines += ["", "Plans, each committed before its run:", ""]
        lines += markdown_table(
            ["plan", "commit", "rule", "outcome"],
            [[f"`{p['name']}`", p.get("commit") or "not committed", f"`{p['rule']}`",
              p.get("outcome") or "-"] for p in plans])
        if earlier is not None:
            lines += ["", "The defaults these plans start from hold the pick of an earlier "
                      "calibration that ran without a plan ([its report](../report.md)), and "
                      "its rule "
                      "changed after its first result: " + _unplanned_history(earlier)
                      + " Under the rule it replaced, the printed heading jump would have "
                      "stayed the default; the held-out check below runs the chosen reading "
                      "against it."]
    return lines + [""]


def _family_lines(readings: dict[str, Any]) -> list[str]:
    """Each layout family's range of every table's gap over its members (never its best)."""
    families: dict[str, list[dict[str, Any]]] = {}
    for r in readings.values():
        if r.get("family"):
            families.setdefault(r["family"], []).append(r)
    if not families:
        return []
    lines = ["## Layout families", "", "Our layouts of each of the paper's two worlds, "
             "declared in the plan before any was scored, every one 30 m x 20 m with 24 "
             "sectors and rooms joined by doorways; each world file says which of its parts "
             "the text fixes and which are our reading, and a member with walls inside a room "
             "departs from the text's empty rooms. Each table's gap as a range over the "
             "members (never the best member):", ""]
    rows = []
    for name, members in families.items():
        cells = []
        for t in TABLES:
            gs = [m["per_table"][t]["gap"] for m in members if m["per_table"][t]["gap"]
                  is not None]
            cells.append(f"{min(gs):.3f}-{max(gs):.3f}" if gs else "-")
        rows.append([name, str(len(members)), *cells])
    return lines + markdown_table(["family", "layouts", *[f"T{t}" for t in TABLES]], rows) + [""]


def _held_out_lines(result: dict[str, Any]) -> list[str]:
    """The chosen reading against the printed one on worlds no score saw."""
    checks = result.get("held_out") or []
    if not checks:
        return []
    lines = ["## Held-out worlds", "", "Worlds the calibration never scored (IAS-SS with "
             "integration, 3 robots), the candidate against the printed reading on the same "
             "seeds; a candidate that explores less at one-sided p < 0.05 is not chosen "
             "(the baseline, today's defaults, stays even then, and the check shows it).", ""]
    rows = []
    for c in checks:
        for w, v in c["worlds"].items():
            rows.append([f"`{c['reading']}`", w, str(v["n"]), f"{v['chosen']:.3f}",
                         f"{v['printed']:.3f}", "-" if v["p_less"] is None else
                         f"{v['p_less']:.3g}", "yes" if v["less"] else "no"])
    return lines + markdown_table(["candidate", "world", "trials", "candidate explored",
                                   "printed explored", "p (printed > candidate)",
                                   "significantly less"], rows) + [""]


def _tables_target_lines(readings: dict[str, Any]) -> list[str]:
    """Reading by reading, whether the mean of the eight tables' gaps reaches TABLES_TARGET,
    and if not, which tables keep it above: the gap its worst table would need, the others
    as they are (none, if the others alone already pass the target)."""
    lines = [f"### The target: the mean of the eight tables' gaps at most {TABLES_TARGET:g}",
             "", "The target is the report's (the plan names the score, not a bound). Every "
             "reading is shown, the layout families' members too, though only the plan's "
             "readings may be chosen.", ""]
    rows = []
    for n, r in readings.items():
        gs = {t: r["per_table"][t]["gap"] for t in TABLES}
        if None in gs.values():
            rows.append([f"`{n}`", "-", "-", "a table without a gap"])
            continue
        mean = float(np.mean(list(gs.values())))
        above = [t for t in TABLES if gs[t] > TABLES_TARGET]
        worst = max(TABLES, key=lambda t: gs[t])
        need = TABLES_TARGET * len(TABLES) - (sum(gs.values()) - gs[worst])
        if mean <= TABLES_TARGET:
            why = "reaches it"
        elif need < 0:
            why = (f"not even with Table {worst} at 0: the other tables alone sum past "
                   f"{TABLES_TARGET * len(TABLES):.2f}")
        else:
            why = f"only if Table {worst} came to {need:.3f} (it is {gs[worst]:.3f})"
        rows.append([f"`{n}`", f"{mean:.3f}",
                     ", ".join(f"{t} ({gs[t]:.3f})" for t in above) or "none", why])
    return lines + markdown_table(["reading", "mean of tables", f"tables above "
                                   f"{TABLES_TARGET:g}", "reaches the target"], rows) + [""]


def _plan_lines(result: dict[str, Any]) -> list[str]:
    """Which plan the run followed, its commit, and whether the file held still."""
    p = result.get("plan")
    if not p:
        return []
    return [f"Plan `{p['name']}` (`{p['path']}`, sha256 {p['sha256'][:12]}): "
            + (f"read from commit {p['commit'][:12]}, committed before the run" if p["commit"]
               else "NOT committed as it was run: no plan is on record for this choice")
            + (f"; the run's code at commit {p['code'][:12]}" if p.get("code") else "")
            + f"; score `{p['score']}`, rule `{p['rule']}`. "
            + ("The file was unchanged at the end of the run." if result.get("choice_written")
               else "The file changed during the run, so no choice is written."), ""]


def _why(result: dict[str, Any]) -> str:
    """Why the chosen reading was chosen, worded as the rule's table below words it."""
    if not result.get("choice_written", True) or result.get("excluded_by_held_out"):
        return str(result["why"])  # a held-out exclusion or no choice: as the run wrote it
    pick, why = rule_outcomes(result).get(result.get("rule", "effects-point"), (None, ""))
    return why if pick == result["chosen"] else str(result["why"])


def _boot_intro(readings: dict[str, Any]) -> str:
    r = next(iter(readings.values()))["bootstrap"]
    return (f"Its standard error is the sd of that figure over {r['draws']} bootstrap draws "
            f"of whole trials (seed {r['seed']}; trial i of every condition shares its seed, "
            "so a draw keeps the cells of one trial together and counts a run that several "
            "conditions repeat once), recomputed here from each reading's trials.csv. The "
            "choice follows the plan's code, whose two-standard-error tie takes the errors "
            "that treat the cells as independent (smaller ones); the pick under the "
            "bootstrap's errors is given beside it. ")


def _boot_choice_lines(result: dict[str, Any]) -> list[str]:
    """The reading the same rule picks when its tie margin takes the bootstrap's errors."""
    if not all("bootstrap" in r for r in result["readings"].values() if not r.get("family")):
        return [""]
    pick, why = rule_outcomes(result, bootstrap=True)[result.get("rule", "effects-point")]
    same = pick == result["chosen"]
    return ["", f"With the bootstrap's errors in the tie, the rule picks `{pick}`"
            + (" too" if same else f" instead ({why})") + ".", ""]


def _saturation_lines(readings: dict[str, Any]) -> list[str]:
    """Table 9 by radius for each distinct radius suite: merges per robot and the trials
    that are the same run as the same seed's at another radius."""
    groups: list[tuple[list[str], dict[str, Any]]] = []
    for n, r in readings.items():
        sat = r.get("saturation") or {}
        if not any(k[:1].isdigit() for k in sat):
            continue
        for names, other in groups:
            if other == sat:
                names.append(n)
                break
        else:
            groups.append(([n], sat))
    if not groups:
        return []
    radii = sorted({k for _, sat in groups for k in sat if k[:1].isdigit()}, key=float)
    rows = [[", ".join(f"`{n}`" for n in names),
             *[f"{sat[k]['merges_mean']:.1f} ({sat[k]['identical']}/{sat[k]['trials']})"
               if k in sat else "-" for k in radii],
             f"{sat['distinct']} of {sat['runs']}"] for names, sat in groups]
    step = [n for names, sat in groups for n in names
            if readings[n]["claims"].get("radius decay") is True
            and all(sat[k]["identical"] == sat[k]["trials"] for k in radii
                    if float(k) >= 24.0)]
    note = ([f"Where Table 9's decay holds here ({', '.join(f'`{n}`' for n in step)}), the "
             "radii from 24 m on are one run: it is a step down from the peak to 24 m, and "
             "the paper's fall from 24 to 40 m is not tested.", ""] if step else [])
    return ["## Table 9: merges and identical runs by radius", "",
            "Merges per robot (mean), and in brackets the trials that are the same run as "
            "the same seed's at another radius (every per-robot figure equal). Where every "
            "pair merges at every chance, the radius changes nothing, so no setting that acts "
            "through merges can make those radii differ.", ""] + markdown_table(
        ["readings", *[f"{k} m" for k in radii], "distinct runs"], rows) + ["", *note]


def _earlier(out: Path, result: dict[str, Any]) -> dict[str, Any] | None:
    """The unplanned calibration.json beside OUT, for a plan's report (None if none)."""
    path = Path(out).parent / "calibration.json"
    if not result.get("plans") or not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    historic = "rule" not in data and data.get("chosen") in data.get("readings", {})
    return data if historic else None


def write_calibration_report(out: Path, result: dict[str, Any]) -> Path:
    readings = result["readings"]
    earlier = _earlier(out, result)
    claims = _claims(result)
    boot = all("bootstrap" in r for r in readings.values())
    chosen = readings[result["chosen"]]
    plot_gaps(readings, out / "gaps.png", tables=result.get("score") == "tables")
    head = ["reading", "settings", "trials", "gap ± SE (all cells)", "cells but T2",
            "mean of tables",
            *[f"T{t}" for t in TABLES], "claims held"]
    lines = ["# swarm-map: calibration of the paper's open readings", "",
             f"Each reading is one set of settings applied to every suite (Tables 2-9: the "
             f"strategy, integration and radius suites, {result['iterations']} iterations). "
             "The gap is the mean of |ours - paper| over the cells of the tables. "
             + (_boot_intro(readings) if boot else
                "Its standard error is our means' standard errors with the paper's figures "
                "taken as exact; that treats the cells as independent, which they are not "
                "(the cells of one trial share its runs), so it understates. ")
             + "Beside it: the gap over the cells but Table 2's two, and the mean of the "
             "eight tables' gaps, each table counted once. The explored measure of every "
             "cell is the suites' `explored` column. The claims are "
             + ", ".join(f"{c} ({CLAIM_TABLES[c]})" for c in claims)
             + ("; Table 9's decay (best radius at most 24 m, the largest radius lower at "
                "one-sided p < 0.05) is shown too" if "radius decay" not in claims else "")
             + ".", "",
             *([f"`{result['baseline']}` is the defaults of the call: "
                + ", ".join(f"`{k}={v}`" for k, v in result["defaults"].items()) + ".", ""]
               if result.get("defaults") else []),
             *_plan_lines(result),
             (f"## Chosen reading: `{result['chosen']}`" if result.get("choice_written", True)
              else f"## No choice written (the baseline `{result['chosen']}` is shown)"), "",
             f"Settings: {', '.join(f'`{s}`' for s in chosen['sets']) or 'today’s defaults'}. "
             f"Gap {_g(chosen['gap'], _boot(chosen, 'cells') if boot else chosen['se'])} "
             f"over {chosen['cells']} cells, mean of the tables' gaps "
             f"{_g(_tables_mean(chosen), _boot(chosen, 'tables'))}; "
             f"{sum(chosen['claims'][c] is True for c in claims)} of {len(claims)} claims "
             f"hold. Chosen as {_why(result)}.", *_boot_choice_lines(result)]
    reached = [n for n, r in readings.items() if r["gap"] is not None and r["gap"] <= GAP_TARGET]
    if result.get("score") == "tables":
        lines += _tables_target_lines(readings)
    elif reached:
        lines += [f"Readings within the target gap of {GAP_TARGET:g}: "
                  + ", ".join(f"`{n}`" for n in reached) + ".", ""]
    else:
        best = min((n for n in readings if readings[n]["gap"] is not None),
                   key=lambda n: readings[n]["gap"])
        worst = max(TABLES, key=lambda t: readings[best]["per_table"][t]["gap"] or 0.0)
        lines += [f"No reading reaches the target gap of {GAP_TARGET:g}. The closest is "
                  f"`{best}` ({_g(readings[best]['gap'], readings[best]['se'])}); its "
                  f"largest table gap is Table {worst} "
                  f"({_g(readings[best]['per_table'][worst]['gap'])}).", ""]
    lines += ["![gap per table](gaps.png)", "", "## Readings", ""]
    lines += markdown_table(head, _rows(readings, claims))
    lines += ["", "## Claims per reading", ""]
    lines += ["\"Right way, p >= 0.05\": the effect points the paper's way, but its test "
              f"misses p < 0.05 at {plural(result['trials'], 'trial')}; whether a reading "
              "keeps the claim then depends on the choice rule (below). `swarm experiment "
              "all` at the paper's scale tests the claims of the reading chosen.", ""]
    lines += markdown_table(["reading", *CLAIMS], _claims_rows(readings))
    lines += ["", *_rule_lines(result, earlier), *_family_lines(readings),
              *_held_out_lines(result), *_saturation_lines(readings)]
    lines += ["## The trade-off against today's defaults", ""]
    lines += _tradeoffs(readings, result["baseline"]) or ["- only today's defaults were run."]
    if result["screen"]:
        lines += ["", "## First stage: one choice at a time "
                  f"({plural(result['screen_trials'], 'trial')})", "",
                  "The second stage above runs today's defaults, the best single choice and "
                  "the greedy unions of the choices that narrowed the gap here.", ""]
        lines += markdown_table(head, _rows(result["screen"]))
    lines += ["", "## Run", "",
              f"- Trials per reading in the final stage: {result['trials']}; "
              f"{result['jobs']} runs at a time; the call took {result['wall_s']:.0f} s "
              f"on {result.get('machine', 'this machine')} (a call run again resumes: "
              "it reuses the runs and trials.csv of the calls before it, whose time this "
              "does not count).",
              *([f"- {result['runs']} distinct runs, whose own wall times, whether run in "
                 f"this call or reused from an earlier one, sum to {result['runs_wall_s']:.0f} s: "
                 f"{result['runs_wall_s'] / result['jobs'] / 60:.0f} min at {result['jobs']} "
                 "at a time before the time between runs, for a call that runs them all."] if result.get("runs") else []),
              "- A standard error needs two trials: with one, none is given, and any "
              "difference counts.",
              "- Every run of a reading is kept in its folder here: the same call resumes, "
              "and a reading run again with more trials runs only the new ones.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
