"""The tools' installed commands: each checks that the `[tools]` extra is installed before it imports its
module (an import error from deep inside a figure would say nothing of what to install)."""
from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

EXTRA = "tools"
EXTRA_MODULES = ("matplotlib", "tqdm", "foxglove", "mcap", "mcap_ros2")   # pyproject.toml's [tools] extra


def missing_modules() -> list[str]:
    return [m for m in EXTRA_MODULES if importlib.util.find_spec(m) is None]


def run(module: str, argv=None) -> int:
    """module's main(argv), or exit 2 with the extra to install when it is missing."""
    missing = missing_modules()
    if missing:
        prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else module
        print(f"{prog}: needs the [{EXTRA}] extra ({', '.join(missing)} not installed): "
              f"pip install 'qball-sitl[{EXTRA}]' (in a checkout: .venv/bin/pip install -e '.[{EXTRA}]')",
              file=sys.stderr)
        return 2
    return importlib.import_module(module).main(argv)


def _command(module: str):
    def main(argv=None) -> int:
        return run(module, argv)
    main.__doc__ = f"{module}.main, once the [{EXTRA}] extra is there."
    return main


experiment = _command("tools.study.experiment")
live_experiment = _command("tools.flights.live_experiment")
flight_log = _command("tools.flight_export")
report = _command("tools.study.report")
stability = _command("tools.study.stability")
tune = _command("tools.study.tune")
tune_grnn = _command("tools.study.tune_grnn")
tune_rule = _command("tools.study.tune_rule")
sweep = _command("tools.study.sweep")
ardupilot_flight = _command("tools.flights.ardupilot_flight")
response_probe = _command("tools.bench.response_probe")
