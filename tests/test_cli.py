"""The ``ilc-pin`` command as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import ilc_pin
from ilc_pin.app.cli import main
from ilc_pin.model.posture import default_start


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


ARMS = Path(__file__).parent / "data" / "arms"


def test_run_any_urdf_with_no_scenario_designs_one(tmp_path: Path, capsys) -> None:
    """``run --urdf ARM``: the generic scenario of that arm; ``--set`` and ``--q0`` reach it."""
    so100 = str(ARMS / "so100.urdf")
    q0 = ["0", "1.2", "-1.2", "0.6", "0"]
    out = tmp_path / "so100"
    args = ["run", "--urdf", so100, "--plant", "ideal", "--trials", "2", "--no-viewer-html"]
    code = main([*args, "--q0", *q0, "--set", "cost.R=0.5", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "so100" in printed and "best: trial" in printed
    config = json.loads((out / "summary.json").read_text())["config"]
    assert config["arm"]["urdf"] == str(Path(so100).resolve())
    assert config["arm"]["ee_frame"] == "gripper" and config["arm"]["q0"] == [float(v) for v in q0]
    assert config["cost"]["R"] == 0.5 and config["environment"]["type"] == "divergent_field"
    assert (out / "trajectories.png").is_file()


def test_a_run_says_and_records_the_end_effector_chain_and_start_it_picked(
    tmp_path: Path, capsys
) -> None:
    """panda-wall on the Piper: its fingers locked, the tip link and a start picked, both told."""
    piper = ARMS / "piper.urdf"
    out = tmp_path / "piper"
    args = ["run", "panda-wall", "--urdf", str(piper), "--plant", "ideal", "--trials", "1"]
    code = main([*args, "--no-plots", "--no-viewer-html", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    with pytest.warns(UserWarning, match="placeholders"):  # the Piper's 100 N·m everywhere
        arm = ilc_pin.Arm.from_urdf(piper)
    q0 = default_start(arm)
    recorded = json.loads((out / "summary.json").read_text())["arm"]
    assert recorded == {
        "ee_frame": "link6",
        "chain": [f"joint{k}" for k in range(1, 7)],
        "locked_joints": {"joint7": 0.0, "joint8": 0.0},
        "q0": q0.tolist(),
        "picked": ["ee_frame", "q0"],
    }
    joints = ", ".join(f"joint{k}" for k in range(1, 7))
    said = f"arm: end effector 'link6' (picked: the tip of its chain), chain {joints}; locked "
    assert f"{said}joint7 = 0, joint8 = 0\n" in printed
    assert f"  q0 = [{', '.join(f'{v:.4g}' for v in q0)}] (picked)\n" in printed


def test_scenario_options_fail_in_one_line(tmp_path: Path, capsys) -> None:
    so100 = str(ARMS / "so100.urdf")
    cases = {
        "write section.key=VALUE": ["run", "--set", "trials=3"],
        "unknown key 'stifness'": ["run", "--set", "environment.stifness=3"],
        "q0 must have 5 entries": ["run", "--urdf", so100, "--q0", "0", "0"],
        "[task_trajectory] start and end have 3 entries, but the 'pose' task has 6": [
            "run", "panda-wall", "--task", "pose",
        ],
        "give --urdf (a file) or --robot (a name), not both": [
            "run", "--urdf", so100, "--robot", "panda",
        ],
    }  # fmt: skip
    for expected, argv in cases.items():
        assert main([*argv, "--out", str(tmp_path / "never")]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert expected in err and "\n" not in err, err
    assert not (tmp_path / "never").exists()


def test_info_says_which_efforts_are_estimated(capsys) -> None:
    """Koch v1.1 gives no effort limits: info marks every joint's as estimated."""
    assert main(["info", str(ARMS / "koch_v1_1.urdf"), "--backend", "vm"]) == 0
    printed = capsys.readouterr()
    assert printed.out.count("(estimated)") == 5 and "end effector gripper_tcp" in printed.out
    warning = [line for line in printed.err.splitlines() if "warning" in line]
    assert len(warning) == 1 and warning[0].startswith("ilc-pin: warning: the URDF gives no effort")


def test_run_no_plots_writes_every_result_but_the_figures(tmp_path: Path) -> None:
    folder = tmp_path / "out"
    argv = ["run", "--plant", "ideal", "--trials", "2", "--no-plots", "--out", str(folder)]
    assert main(argv) == 0
    assert list(folder.glob("*.png")) == []
    assert (folder / "summary.json").is_file() and (folder / "viewer.html").is_file()
    assert len(list((folder / "trials").glob("*.npz"))) == 2
