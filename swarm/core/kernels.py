"""The compiled inner loops of the per-tick work (`swarm/core/_kernels.pyx`, built by
`pip install`): the scan's inverse sensor model, the pheromone deposit, a peer layer's
resampling and fusion, pheromone reads, the laser's ray cast and the check of a broadcast's
items. See that file for what each does;
`tests/reference_impl.py` holds their numpy forms."""

from __future__ import annotations

try:
    from swarm.core._kernels import (
        broadcast_items,
        deposit,
        materialize,
        merge_occupancy,
        merge_occupancy_codes,
        merge_pheromone,
        merge_pheromone_codes,
        merge_trace,
        merge_trace_codes,
        note_blocks,
        pheromone_at,
        ray_cast,
        sample_intervals,
        scan_update,
        warp_index,
    )
except ImportError as exc:  # a source tree nobody installed, or a stale build
    raise ImportError(
        "swarm's compiled kernels (swarm/core/_kernels.pyx) are not built in this checkout: run "
        "`make venv` or `pip install -e .` (it needs a C compiler and the Python headers, "
        f"e.g. `apt install gcc python3-dev`): {exc}") from exc

__all__ = ["broadcast_items", "deposit", "materialize", "merge_occupancy", "merge_occupancy_codes",
           "merge_pheromone", "merge_pheromone_codes", "merge_trace", "merge_trace_codes",
           "note_blocks", "pheromone_at", "ray_cast", "sample_intervals", "scan_update",
           "warp_index"]
