"""Import boundaries (docs/design.md, processes), checked in a fresh interpreter each, like
click's test_imports: the pure core (every module of `swarm.core`) loads nothing of the
other subpackages nor zenoh, pymunk or click; the log (`swarm.runlog`) loads no zenoh,
pymunk or click either; `import swarm` alone loads no subpackage and none of their
dependencies; a robot agent never loads pymunk. The controls show that the probe does see
a forbidden import when there is one.

The import contracts of `make lint` (pyproject.toml, `lint-imports`) hold the layers and
forbid any import circle; their controls here plant a circle or an upward import in the
code's own import graph (grimp's, the graph import-linter checks) and see the contract
break where it was planted."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import grimp
import pytest
from importlinter import api
from importlinter.contracts.acyclic_siblings import AcyclicSiblingsContract
from importlinter.contracts.layers import LayersContract

from tests.conftest import ROOT

proc = pytest.mark.proc  # the probes start a fresh interpreter

# the process-side dependencies that the pure layers must never pull in
PROCESS_LIBS = ("zenoh", "pymunk", "click")
# every package of the project that is not the pure core
NOT_CORE = ("swarm.runlog", "swarm.runtime", "swarm.analysis", "swarm.cli", "world_server",
            "robot_agent")
# what the subpackages need, which a bare `import swarm` (its version) must not cost
HEAVY = ("numpy", "scipy", "msgpack", "zstandard", "mcap", "matplotlib", "PIL", "zenoh",
         "pymunk", "click", "tqdm", "google.protobuf")

PROBE = """
import importlib, json, pkgutil, sys
walked = []
for name in {packages!r}:  # every module of these packages, subpackages too
    pkg = importlib.import_module(name)
    walked.append(name)
    for info in pkgutil.walk_packages(pkg.__path__, name + "."):
        importlib.import_module(info.name)
        walked.append(info.name)
for name in {modules!r}:
    importlib.import_module(name)
print(json.dumps({{"walked": walked, "loaded": sorted(sys.modules)}}))
"""


def probe(packages: tuple[str, ...] = (), modules: tuple[str, ...] = ()) -> tuple[list[str],
                                                                                  set[str]]:
    """(the modules walked, every module then in sys.modules) of a fresh interpreter that
    imported every module of `packages` and the `modules`."""
    code = PROBE.format(packages=list(packages), modules=list(modules))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    data = json.loads(out.stdout)
    return data["walked"], set(data["loaded"])


def loaded_roots(*modules: str) -> set[str]:
    """Top-level names in sys.modules after importing `modules` in a fresh interpreter."""
    return {name.split(".")[0] for name in probe(modules=modules)[1]}


def loaded_under(loaded: set[str], package: str) -> list[str]:
    """The loaded modules that are `package` or inside it."""
    return sorted(m for m in loaded if m == package or m.startswith(package + "."))


@pytest.fixture(scope="module")
def core() -> tuple[list[str], set[str]]:
    return probe(packages=("swarm.core",))


@pytest.fixture(scope="module")
def runlog() -> tuple[list[str], set[str]]:
    return probe(packages=("swarm.runlog",))


@proc
def test_the_walk_imports_every_module_of_the_core(core):
    walked, loaded = core
    for name in ("swarm.core.geometry", "swarm.core.sensing", "swarm.core.robot",
                 "swarm.core.tiles", "swarm.core.world", "swarm.core.kernels"):
        assert name in walked and name in loaded
    assert len(walked) >= 18, walked


@proc
@pytest.mark.parametrize("package", NOT_CORE)
def test_the_core_loads_no_other_subpackage(core, package):
    _, loaded = core
    assert loaded_under(loaded, package) == []


@proc
@pytest.mark.parametrize("forbidden", [*PROCESS_LIBS, "matplotlib"])
def test_the_core_loads_no_process_libraries(core, forbidden):
    _, loaded = core
    assert "numpy" in loaded  # the probe did import the core
    assert loaded_under(loaded, forbidden) == []


@proc
def test_the_walk_imports_every_module_of_the_log(runlog):
    walked, loaded = runlog
    for name in ("swarm.runlog.writer", "swarm.runlog.reader", "swarm.runlog.views",
                 "swarm.runlog.replay", "swarm.runlog.inspection", "swarm.runlog.render",
                 "swarm.runlog.frames", "swarm.runlog.summary"):
        assert name in walked and name in loaded


@proc
@pytest.mark.parametrize("forbidden", [*PROCESS_LIBS, "matplotlib"])
def test_the_log_loads_no_process_libraries(runlog, forbidden):
    """matplotlib too: `swarm.runlog.render` imports it only when it draws."""
    _, loaded = runlog
    assert "mcap" in loaded  # the probe did import the log
    assert loaded_under(loaded, forbidden) == []


@proc
@pytest.mark.parametrize("package", ["swarm.runtime", "swarm.analysis", "swarm.cli",
                                     "world_server", "robot_agent"])
def test_the_log_loads_no_process_layer(runlog, package):
    _, loaded = runlog
    assert loaded_under(loaded, package) == []


@proc
def test_republishing_a_log_loads_no_process_libraries_until_it_runs():
    roots = loaded_roots("swarm.runtime.republish")
    assert "swarm" in roots and "mcap" in roots
    assert not {*PROCESS_LIBS, "matplotlib"} & roots


@proc
def test_import_swarm_alone_loads_no_subpackage_and_no_dependency():
    _, loaded = probe(modules=("swarm",))
    assert "swarm" in loaded
    assert [m for m in loaded if m.startswith("swarm.")] == []
    for name in HEAVY:
        assert loaded_under(loaded, name) == [], name


@proc
def test_robot_agent_loads_no_physics():
    roots = loaded_roots("robot_agent.agent")
    assert "zenoh" in roots  # the probe reached the process layer
    assert "pymunk" not in roots
    assert "world_server" not in roots


@proc
def test_the_probe_sees_a_forbidden_import():
    """Controls: the world server does load pymunk, the command line click; a walk of the
    process layer reaches its subpackages' modules and sees zenoh and the log loaded."""
    assert "pymunk" in loaded_roots("world_server.sim")
    assert "click" in loaded_roots("swarm.cli")
    walked, loaded = probe(packages=("swarm.runtime",))
    assert "swarm.runtime.transport.session" in walked  # a subpackage's module
    assert loaded_under(loaded, "zenoh") and loaded_under(loaded, "swarm.runlog")


@proc
def test_the_command_line_loads_no_dask_until_a_cluster_is_asked_for():
    """Dask is imported by `open_cluster` only (`swarm experiment --cluster`)."""
    roots = loaded_roots("swarm.cli", "swarm.analysis.experiment.cluster")
    assert "click" in roots and "swarm" in roots
    assert not {"dask", "distributed", "asyncssh", "tornado"} & roots


CONTRACT_TYPES = {"layers": LayersContract, "acyclic_siblings": AcyclicSiblingsContract}


def contract_checks(graph: grimp.ImportGraph) -> dict[str, Any]:
    """Each contract of pyproject.toml (by type) checked on `graph`."""
    config = api.read_configuration(str(ROOT / "pyproject.toml"))
    out = {}
    for c in config["contracts_options"]:
        options = {k: v for k, v in c.items() if k not in ("name", "type")}
        contract = CONTRACT_TYPES[c["type"]](c["name"], config["session_options"], options)
        out[c["type"]] = contract.check(graph, verbose=False)
    return out


@pytest.fixture
def graph() -> grimp.ImportGraph:
    """The import graph of the project's packages, imports inside functions included."""
    config = api.read_configuration(str(ROOT / "pyproject.toml"))
    return grimp.build_graph(*config["session_options"]["root_packages"], cache_dir=None)


def circles(graph: grimp.ImportGraph) -> dict[str, set[tuple[str, str]]]:
    """The no-circle contract's verdict: per package, the imports that would break its
    circles (empty when it holds)."""
    check = contract_checks(graph)["acyclic_siblings"]
    return check.metadata["cycle_breakers_by_package"]


@pytest.mark.unit
def test_the_contracts_are_the_layers_and_no_circle(graph):
    checks = contract_checks(graph)
    assert set(checks) == {"layers", "acyclic_siblings"}
    assert checks["layers"].kept
    config = api.read_configuration(str(ROOT / "pyproject.toml"))
    (layers,) = [c for c in config["contracts_options"] if c["type"] == "layers"]
    assert layers["layers"][-1] == "swarm.core" and layers["layers"][0] == "swarm.cli"


@pytest.mark.unit
@pytest.mark.parametrize("importer, imported, package", [
    ("swarm.core.geometry", "swarm.core.robot", "swarm.core"),  # two modules of a package
    ("swarm.analysis.paper", "swarm.analysis.report.claims", "swarm.analysis"),  # across two
    ("swarm.analysis.experiment.plan", "swarm.analysis.experiment.suite",
     "swarm.analysis.experiment"),
])
def test_the_circle_contract_breaks_on_a_planted_circle(graph, importer, imported, package):
    assert graph.find_shortest_chain(importer=imported, imported=importer) is not None
    assert package not in circles(graph)
    graph.add_import(importer=importer, imported=imported)
    assert package in circles(graph)


@pytest.mark.unit
@pytest.mark.parametrize("importer, imported", [
    ("swarm.core.grid", "swarm.runlog.reader"),  # the core reaching up
    ("swarm.runlog.reader", "swarm.runtime.launcher"),
    ("robot_agent.agent", "world_server.sim"),  # the two processes are independent
    ("swarm.analysis.paper", "swarm.cli"),
])
def test_the_layers_contract_breaks_on_a_planted_upward_import(graph, importer, imported):
    graph.add_import(importer=importer, imported=imported)
    assert not contract_checks(graph)["layers"].kept
