"""A robot deployment must not pull in the simulator or the learning stack."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

FORBIDDEN = ("pybullet", "stable_baselines3", "flipperctl.sim", "gymnasium")


def _modules_after(code: str) -> list[str]:
    script = textwrap.dedent(code) + textwrap.dedent("""
        import json, sys
        print(json.dumps(sorted(sys.modules)))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _forbidden(mods: list[str]) -> list[str]:
    return [m for m in mods if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)]


def test_import_hardware_leaves_out_sim_pybullet_sb3():
    mods = _modules_after("import flipperctl.hardware, flipperctl.hardware.virtual, flipperctl.tools.hardware_commands")
    assert "flipperctl.hardware.controller" in mods
    assert _forbidden(mods) == []


def test_deploy_path_leaves_out_sim_pybullet_sb3():
    mods = _modules_after("""
        import time
        from flipperctl.tools.hardware_commands import main
        rc = main(["deploy", "--policy", "hold", "--channel", "import_check_%d" % time.monotonic_ns(), "--duration", "0.3"])
        assert rc == 0, rc
    """)
    assert "flipperctl.hardware.deploy" in mods and "canopen" in mods
    assert _forbidden(mods) == []
    assert "torch" not in mods  # the built-in policies need no inference runtime


def test_the_simulator_imports_nothing_of_the_hardware_layer():
    mods = _modules_after("""
        import pkgutil, importlib
        import flipperctl.sim
        for m in pkgutil.iter_modules(flipperctl.sim.__path__):
            importlib.import_module("flipperctl.sim." + m.name)
    """)
    assert "flipperctl.sim.env" in mods
    assert [m for m in mods if m == "flipperctl.hardware" or m.startswith("flipperctl.hardware.")] == []
