"""Every stored result under ``benchmarks/results/``: what makes it, what it reads, how to remake it.

A :class:`Result` names the modules that make it (a benchmark or command, and what it runs only
when it runs: the in-process simulator, or the services' processes), the data it reads beyond
the turbine's tables, the commands that remake it (argv from the repository's top;
``windfarm-apc ...`` is the console command, ``python ...`` this interpreter), a ``--quick``
form of them for CI's smoke check (``{out}`` is a scratch folder), and whether the README shows
it (``make bench`` runs those). ``provenance.py`` fingerprints the inputs;
``scripts/results_check.py`` names the stale results.
"""

from __future__ import annotations

from dataclasses import dataclass

# What a run imports only when it runs (inside functions) is declared with it.
SIM = ("windfarm_apc.tools.simulator",)
SERVICES = (
    "windfarm_apc.tools.networked",
    "windfarm_apc.tools.launcher",
    "windfarm_apc_services.plant.node",
    "windfarm_apc_services.turbine_agent.node",
    "windfarm_apc_services.farm_controller.node",
    "windfarm_apc_services.telemetry.node",
)
TURBINE = ("windfarm_apc.tools.single_turbine",)

# the data every run reads (the turbine's tables, the PJM signal, the greedy curve); ROSCO's
# files (windfarm_apc/data/dtu10mw/rosco/) only a run on ROSCO reads
COMMON_DATA = ("windfarm_apc/data",)
NOT_COMMON = ("windfarm_apc/data/dtu10mw/rosco/",)
ROSCO_DATA = ("windfarm_apc/data/dtu10mw/rosco",)
SCENARIOS = ("scenarios",)

RESULTS_DIR = "benchmarks/results"


@dataclass(frozen=True)
class Result:
    modules: tuple[str, ...]
    data: tuple[str, ...] = ()
    commands: tuple[tuple[str, ...], ...] = ()
    quick: tuple[tuple[str, ...], ...] = ()
    shown: bool = False  # the README quotes it: `make bench` runs it


def _cli(*argv: str) -> tuple[str, ...]:
    return ("windfarm-apc", *argv)


def _bench(name: str, *argv: str) -> tuple[str, ...]:
    return ("python", "-m", f"windfarm_apc.tools.bench.{name}", *argv)


# The step-test rows docs/turbine.md's table quotes (scripts/docs_figures.py checks them): folder
# name, flags; each but the latch row also runs with --speed-margin 0 (the study's law taken
# literally) into ``<name>-literal``.
STEP_TESTS = (
    ("II-ti0", ("--mode", "II", "--ti", "0")),
    ("II-ti5", ("--mode", "II", "--ti", "0.05")),
    ("I-ti0", ("--mode", "I", "--ti", "0")),
    ("I-ti5", ("--mode", "I", "--ti", "0.05")),
    ("I-latch-ti0", ("--mode", "I", "--ti", "0", "--mode-i-latch")),
)
STEP_DIR = f"{RESULTS_DIR}/docs-figures/step-test"


def _step_tests() -> tuple[tuple[str, ...], ...]:
    out = []
    for name, flags in STEP_TESTS:
        out.append(_cli("step-test", *flags, "--out", f"{STEP_DIR}/{name}"))
        if "--mode-i-latch" not in flags:
            out.append(
                _cli(
                    "step-test",
                    *flags,
                    "--speed-margin",
                    "0",
                    "--out",
                    f"{STEP_DIR}/{name}-literal",
                )
            )
    return tuple(out)


R = RESULTS_DIR
RESULTS: dict[str, Result] = {
    f"{R}/control": Result(
        ("windfarm_apc.tools.bench.control", *SIM),
        SCENARIOS,
        (
            _cli(
                "bench",
                "control",
                "--out",
                f"{R}/control",
                "--seeds",
                "1,2,3,4,5",
                "--ti",
                "5",
                "--workers",
                "2",
                "--turbine-controllers",
                "study",
            ),
        ),
        (
            _cli(
                "bench",
                "control",
                "--out",
                "{out}/control",
                "--quick",
                "--seeds",
                "1",
                "--scenarios",
                "setpoint-steps",
                "--laws",
                "closed_loop_aw,closed_loop",
            ),
        ),
        shown=True,
    ),
    # the default law (fixed and available-power shares) and hycon on seeds none was tuned on
    f"{R}/control-heldout": Result(
        ("windfarm_apc.tools.bench.control", *SIM),
        SCENARIOS,
        (
            _cli(
                "bench",
                "control",
                "--out",
                f"{R}/control-heldout",
                "--seeds",
                "21,22,23,24,25,26,27,28,29,30",
                "--ti",
                "5",
                "--workers",
                "2",
                "--laws",
                "closed_loop_aw,closed_loop_aw@available,hycon",
                "--turbine-controllers",
                "study",
            ),
        ),
    ),
    f"{R}/fatigue": Result(  # where the thrust DEL comes from; the law's trade-off figure
        ("windfarm_apc.tools.bench.fatigue", "windfarm_apc.tools.bench.control", *SIM),
        SCENARIOS,
        (
            _bench(
                "fatigue",
                "--out",
                f"{R}/fatigue",
                "--seeds",
                "1-5",
                "--scenarios",
                "setpoint-steps,setpoint-steps-equal",
                "--tradeoff",
            ),
        ),
        (
            _bench(
                "fatigue",
                "--out",
                "{out}/fatigue",
                "--seeds",
                "1",
                "--scenarios",
                "setpoint-steps",
                "--quick",
            ),
        ),
    ),
    f"{R}/control-shares": Result(
        ("windfarm_apc.tools.bench.control_shares", *SIM),
        SCENARIOS,
        (
            _cli(
                "bench",
                "control",
                "--out",
                f"{R}/control-shares",
                "--seeds",
                "1,2,3,4,5",
                "--ti",
                "5",
                "--workers",
                "2",
                "--shares",
            ),
        ),
    ),
    f"{R}/estimation": Result(
        ("windfarm_apc.tools.bench.estimation", *SIM),
        (),
        (
            _cli(
                "bench",
                "estimation",
                "--out",
                f"{R}/estimation",
                "--duration",
                "600",
                "--seed",
                "1",
            ),
        ),
        (_cli("bench", "estimation", "--out", "{out}/estimation", "--duration", "60"),),
        shown=True,
    ),
    f"{R}/estimation-cost": Result(
        ("windfarm_apc.tools.bench.estimation_cost", *SIM),
        SCENARIOS,
        (
            _cli(
                "bench",
                "estimation-cost",
                "--out",
                f"{R}/estimation-cost",
                "--seeds",
                "1",
                "--ti",
                "5",
            ),
        ),
    ),
    f"{R}/scale": Result(
        ("windfarm_apc.tools.bench.scale", *SERVICES),
        SCENARIOS,
        (
            _cli(
                "bench",
                "scale",
                "--out",
                f"{R}/scale",
                "--sizes",
                "3,10,30,100,200",
                "--wall-s",
                "60",
            ),
        ),
        (_cli("bench", "scale", "--out", "{out}/scale", "--sizes", "3", "--wall-s", "10"),),
        shown=True,
    ),
    f"{R}/paper": Result(
        ("windfarm_apc.tools.commands.paper", *SIM),
        SCENARIOS,
        (_cli("paper", "--out", f"{R}/paper"),),
        shown=True,
    ),
    f"{R}/derate-scan": Result(
        ("windfarm_apc.tools.derate_scan", *TURBINE),
        (),
        (_cli("derate-scan", "--out", f"{R}/derate-scan"),),
        shown=True,
    ),
    f"{R}/docs-figures/power-curve": Result(
        ("windfarm_apc.tools.commands.power_curve", *TURBINE),
        (),
        (_cli("power-curve", "--out", f"{R}/docs-figures/power-curve"),),
        (_cli("power-curve", "--out", "{out}/power-curve"),),
        shown=True,
    ),
    STEP_DIR: Result(
        ("windfarm_apc.tools.commands.step_test", *TURBINE),
        (),
        _step_tests(),
        (_cli("step-test", "--mode", "II", "--ti", "0", "--out", "{out}/step-test"),),
        shown=True,
    ),
    f"{R}/rosco": Result(
        (
            "windfarm_apc.tools.commands.power_curve",
            "windfarm_apc.tools.commands.step_test",
            "windfarm_apc.tools.commands.rosco_comparison",
            "windfarm_apc.base.rosco",
            *TURBINE,
        ),
        ROSCO_DATA,
        (
            _cli("power-curve", "--turbine-controller", "rosco", "--out", f"{R}/rosco/power-curve"),
            *(
                _cli(
                    "step-test",
                    "--mode",
                    "II",
                    "--ti",
                    ti,
                    "--turbine-controller",
                    "rosco",
                    "--out",
                    f"{R}/rosco/{folder}",
                )
                for ti, folder in (("0", "step-ti0"), ("0.05", "step-ti5"))
            ),
        ),
        shown=True,
    ),
    f"{R}/control-rosco": Result(  # every law on study and on ROSCO turbines (docs/rosco.md)
        ("windfarm_apc.tools.bench.control", "windfarm_apc.base.rosco", *SIM),
        (*SCENARIOS, *ROSCO_DATA),
        (_cli("bench", "control", "--out", f"{R}/control-rosco", "--seeds", "1"),),
        (
            _cli(
                "bench",
                "control",
                "--out",
                "{out}/control-rosco",
                "--quick",
                "--seeds",
                "1",
                "--scenarios",
                "setpoint-steps",
                "--laws",
                "closed_loop_aw",
            ),
        ),
    ),
    f"{R}/operator-steps-rosco": Result(  # scripts/operator_steps.sh with ROSCO turbines
        ("windfarm_apc.tools.bench.control", "windfarm_apc.base.rosco", *SERVICES),
        (*SCENARIOS, *ROSCO_DATA),
        (
            (
                "env",
                "UP_ARGS=--turbine-controller rosco",
                "bash",
                "scripts/operator_steps.sh",
                "out/operator-steps-rosco",
                f"{R}/operator-steps-rosco",
            ),
        ),
    ),
    f"{R}/operator-steps": Result(
        ("windfarm_apc.tools.bench.control", *SERVICES),
        SCENARIOS,
        (("bash", "scripts/operator_steps.sh", "out/operator-steps", f"{R}/operator-steps"),),
        shown=True,
    ),
    f"{R}/law_scale.json": Result(
        ("windfarm_apc.tools.bench.law_scale", *SIM),
        SCENARIOS,
        (_bench("law_scale", "--sizes", "3,30,100"),),
        (_bench("law_scale", "--sizes", "3", "--out", "{out}/law_scale.json"),),
    ),
    f"{R}/near_limit.json": Result(
        ("windfarm_apc.tools.bench.near_limit", *SIM),
        SCENARIOS,
        (_bench("near_limit", "--seeds", "1,2,3,4,5"),),
    ),
    f"{R}/farm_controller.json": Result(
        ("windfarm_apc.tools.bench.farm_controller",),
        (),
        (_bench("farm_controller", "--ticks", "200"),),
        (
            _bench(
                "farm_controller",
                "--sizes",
                "10",
                "--ticks",
                "20",
                "--out",
                "{out}/farm_controller.json",
            ),
        ),
    ),
    f"{R}/farm_available_power.json": Result(
        ("windfarm_apc.tools.bench.farm_available_power",),
        (),
        (_bench("farm_available_power"),),
        (
            _bench(
                "farm_available_power",
                "--sizes",
                "9",
                "--calls",
                "3",
                "--out",
                "{out}/farm_available_power.json",
            ),
        ),
    ),
    f"{R}/plant.json": Result(
        ("windfarm_apc.tools.bench.plant",),
        (),
        (_bench("plant"),),
    ),
    f"{R}/bus.json": Result(
        ("windfarm_apc.tools.bench.bus",),
        (),
        (_bench("bus"),),
    ),
    f"{R}/faults.json": Result(
        ("windfarm_apc.tools.bench.faults", *SERVICES),
        SCENARIOS,
        (_bench("faults"),),
    ),
    f"{R}/load.json": Result(
        ("windfarm_apc.tools.bench.load", *SERVICES),
        SCENARIOS,
        (_bench("load"),),
        (_bench("load", "--quick", "--out", "{out}/load.json"),),
        shown=True,
    ),
    f"{R}/soak.json": Result(
        ("windfarm_apc.tools.bench.soak", *SERVICES),
        SCENARIOS,
        (_bench("soak", "--duration", "1800", "--out", f"{R}/soak.json"),),
    ),
    f"{R}/networked.json": Result(
        ("windfarm_apc.tools.bench.networked", *SERVICES),
        SCENARIOS,
        (_bench("networked"),),
        shown=True,
    ),
}
