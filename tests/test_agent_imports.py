"""A turbine agent imports only what it uses: a farm of a hundred runs a hundred of them, and
each module it drags in costs resident memory in every one (pyarrow, imported through the
in-process simulator, was a third of an agent's 110 MB). The check runs in a fresh interpreter
(``sys.modules`` of this test process holds everything the suite imported)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

# What no agent needs: traces and tables (pyarrow, pandas), plots, the live viewer, the HTTP
# API, the in-process simulator and the other tools
FORBIDDEN = (
    "pyarrow",
    "pandas",
    "matplotlib",
    "rerun",
    "fastapi",
    "uvicorn",
    "scipy",
    "windfarm_apc.tools",
    "windfarm_apc_services.plant",
    "windfarm_apc_services.farm_controller",
    "windfarm_apc_services.telemetry",
)


def imported_by(statement: str) -> list[str]:
    code = f"import json, sys\n{statement}\nprint(json.dumps(sorted(sys.modules)))"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    return json.loads(done.stdout.splitlines()[-1])


@pytest.mark.parametrize(
    "statement",
    [
        "import windfarm_apc_services.turbine_agent.node",
        # the start of a real agent: its settings, its scenario, its controller and estimator
        "from windfarm_apc_services.turbine_agent.node import TurbineAgent\n"
        "from windfarm_apc.base.scenario import load_scenario\n"
        "TurbineAgent(load_scenario('study-realtime'), 'farm1', 'T1')",
    ],
    ids=["module", "agent built"],
)
def test_the_turbine_agent_imports_no_tables_plots_or_tools(statement) -> None:
    modules = imported_by(statement)
    pulled = sorted({f for f in FORBIDDEN for m in modules if m == f or m.startswith(f + ".")})
    assert pulled == [], f"the turbine agent imports {pulled}"
