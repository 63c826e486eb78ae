"""The report of `swarm experiment`: our figures beside the paper's (`claims`), the figures
(`plots`) and `report.md` (`markdown`)."""

from swarm.analysis.report.markdown import write_report

__all__ = ["write_report"]
