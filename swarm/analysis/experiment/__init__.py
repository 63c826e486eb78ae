"""`swarm experiment`: the paper's experiments (Tables 2-9, Figures 5-11) as suites of runs.

- `plan`: the trials of a suite, their settings and seeds;
- `execute`: running them as real `swarm run`s, `jobs` at a time, reusing finished runs;
- `cluster`: or as tasks of a Dask cluster (`--cluster`), each trial on one worker;
- `table`: trials.csv;
- `stats`: every table's statistics from the trial rows alone (with `versus`, IAS-SS
  against the other strategies, and `faults`, the faults suite's), on the primitives of
  `swarm.analysis.statistics`;
- `curves`: coverage against time, read from the trials' logs;
- `calibrate`: the paper's open readings scored against its tables;
- `suite`: the whole of `swarm experiment` (the report is `swarm.analysis.report`).
"""

from swarm.analysis.experiment.execute import Interrupted, Outcome, execute, run_trial
from swarm.analysis.experiment.plan import (
    SUITES,
    ExperimentError,
    Scale,
    Trial,
    base_settings,
    plan,
    settings_key,
    trial_seed,
)
from swarm.analysis.experiment.stats import analyse
from swarm.analysis.experiment.suite import ExperimentResult, run_experiment
from swarm.analysis.experiment.table import read_csv, write_csv

__all__ = [
    "SUITES", "ExperimentError", "ExperimentResult", "Interrupted", "Outcome", "Scale", "Trial",
    "analyse", "base_settings", "execute", "plan", "read_csv", "run_experiment", "run_trial",
    "settings_key", "trial_seed", "write_csv",
]
