"""The ``ilc-pin`` command as a user runs it."""

from __future__ import annotations

import subprocess
import sys

from ilc_pin.app.cli import main


def test_info_on_the_paper_arm(capsys) -> None:
    code = main(
        [
            "info",
            "two_link_planar",
            "--ee-frame",
            "ee",
            "--task",
            "xy",
            "--gravity",
            "0",
            "-9.81",
            "0",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    assert "20 inertial (10 x 2 bodies), 6 base" in out
    assert "joint1" in out and "revolute" in out and "effort 150" in out
    residual = float(out.split("= ")[-1].split()[0])
    assert residual < 1e-9


def test_info_errors_are_one_readable_line(capsys) -> None:
    assert main(["info", "two_link_planar", "--ee-frame", "tool", "--task", "xy"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ilc-pin: error: frame 'tool' not found") and "\n" not in err
    assert main(["info", "/does/not/exist.urdf"]) == 2
    assert "no such URDF file" in capsys.readouterr().err


def test_console_script_runs() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "ilc_pin", "info", "panda", "--ee-frame", "panda_hand"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "DoF          7  (redundant)" in result.stdout
    assert "locked       panda_finger_joint1=0, panda_finger_joint2=0" in result.stdout
