"""The Meshcat viewer, checked in a real headless Chromium: the static HTML and the live page.

Chromium comes from Debian's ``chromium`` package (``make test`` installs it);
the test fails rather than skips without it, so CI always runs it.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from PIL import Image

from ilc_pin import Arm
from ilc_pin.app.outputs import write_outputs
from ilc_pin.app.viewer import ArmGeometry, RunScene, meshcat_server
from ilc_pin.experiment.results import load_results
from ilc_pin.experiment.run import run
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.model.loading import shipped_urdf

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    assert path, "Debian's chromium is needed for the viewer tests: apt-get install chromium"
    return path


def browse(url: str, png: Path, milliseconds: int, attempts: int = 3) -> list[str]:
    """Screenshot ``url`` after ``milliseconds`` of page time; returns the console messages.

    Each call gets its own profile folder: a second Chromium on a shared profile
    hands its work to the first one and waits for it. Software WebGL under a
    virtual-time budget now and then never reaches the budget; such a run is
    killed and tried again.
    """
    for _ in range(attempts):
        profile = tempfile.mkdtemp(prefix="chromium-")
        command = [
            chromium(),
            f"--user-data-dir={profile}",
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--enable-unsafe-swiftshader",
            "--enable-logging=stderr",
            "--v=0",
            "--window-size=800,600",
            f"--virtual-time-budget={milliseconds}",
            f"--screenshot={png}",
            url,
        ]
        try:
            result = subprocess.run(command, capture_output=True, text=True, timeout=45)
        except subprocess.TimeoutExpired:
            continue
        finally:
            shutil.rmtree(profile, ignore_errors=True)
        assert png.is_file(), result.stderr[-2000:]
        return [line for line in result.stderr.splitlines() if "CONSOLE" in line]
    raise AssertionError(f"Chromium did not render {url} in {attempts} attempts of 45 s")


def javascript_errors(console: list[str]) -> list[str]:
    return [line for line in console if "Uncaught" in line or "Error" in line]


def pixels(png: Path) -> np.ndarray:
    return np.asarray(Image.open(png).convert("RGB")).astype(int)


def orange(image: np.ndarray) -> np.ndarray:
    """Mask of the 2-link arm's orange forearm (URDF colour 0.95, 0.55, 0.15, lit)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (r > 150) & (g > 0.35 * r) & (g < 0.75 * r) & (b < 0.35 * r)


def viridis_dark(image: np.ndarray) -> np.ndarray:
    """Mask of the first trial's colour (viridis 0: dark purple, 68, 1, 84)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (b > r) & (r > g + 25) & (g < 80) & (b < 160)


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two arm-plant trials of the paper's Scenario 1, with viewer.html written by run()."""
    folder = tmp_path_factory.mktemp("viewer") / "run"
    scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": 2})
    write_outputs(run(scenario, folder), plots=False)
    return folder


def test_static_viewer_renders_the_arm_moving_and_the_trial_paths(
    paper_run: Path, tmp_path: Path
) -> None:
    html = paper_run / "viewer.html"
    assert html.stat().st_size > 100_000  # the viewer's JavaScript is inlined: no server needed
    early, late = tmp_path / "early.png", tmp_path / "late.png"
    console = browse(html.as_uri(), early, 300) + browse(html.as_uri(), late, 2500)
    assert javascript_errors(console) == []
    a, b = pixels(early), pixels(late)
    background = np.median(a.reshape(-1, 3), axis=0)
    drawn = np.any(np.abs(a - background) > 40, axis=-1)
    assert drawn.mean() > 0.01  # not a blank canvas
    # the forearm is on screen at both times and has moved in between
    arm_a, arm_b = orange(a), orange(b)
    assert arm_a.sum() > 300 and arm_b.sum() > 300
    centroid_a = np.argwhere(arm_a).mean(axis=0)
    centroid_b = np.argwhere(arm_b).mean(axis=0)
    assert np.linalg.norm(centroid_a - centroid_b) > 20  # pixels
    # the first trial's path is drawn in its viridis colour
    assert viridis_dark(b).sum() > 50


def test_live_viewer_page_shows_the_scene(paper_run: Path, tmp_path: Path) -> None:
    scenario, _, rollouts = load_results(paper_run)
    with meshcat_server() as vis:
        setup = build(scenario)
        scene = RunScene(setup, vis)
        for i, rollout in enumerate(rollouts):
            scene.add_trial(i, rollout, len(rollouts))
        scene.show_configuration(setup.q0)
        png = tmp_path / "live.png"
        console = browse(vis.url(), png, 3000)
    assert javascript_errors(console) == []
    image = pixels(png)
    assert orange(image).sum() > 300
    assert viridis_dark(image).sum() > 50


def test_view_command_writes_html_from_an_existing_folder(paper_run: Path, tmp_path: Path) -> None:
    """`ilc-pin view` replays a saved run without rerunning it, for any chosen trial."""
    from ilc_pin.app.cli import main

    before = sorted(p.stat().st_mtime_ns for p in (paper_run / "trials").iterdir())
    out = tmp_path / "trial1.html"
    assert main(["view", str(paper_run), "--trial", "1", "--html", str(out)]) == 0
    assert out.stat().st_size > 100_000
    assert sorted(p.stat().st_mtime_ns for p in (paper_run / "trials").iterdir()) == before
    assert main(["view", str(paper_run), "--trial", "9", "--html", str(out)]) == 2
    assert main(["view", str(paper_run), "--trial", "0", "--html", str(out)]) == 2


def test_core_library_does_not_import_meshcat_or_matplotlib() -> None:
    code = (
        "import ilc_pin, ilc_pin.experiment.run, ilc_pin.app.cli, sys; "
        "print('meshcat' in sys.modules, 'matplotlib' in sys.modules)"
    )
    out = subprocess.run(
        [__import__("sys").executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False False"


def test_missing_mesh_warns_and_draws_a_skeleton_on_the_true_joint_positions(
    tmp_path: Path,
) -> None:
    text = shipped_urdf("two_link_planar").read_text()
    box = '<geometry><box size="0.50 0.04 0.04"/></geometry>'
    assert box in text
    urdf = tmp_path / "missing_mesh.urdf"
    urdf.write_text(
        text.replace(box, '<geometry><mesh filename="package://nowhere/l1.stl"/></geometry>')
    )
    arm = Arm.from_urdf(urdf, "ee", "xy")
    with pytest.warns(UserWarning, match="could not be found.*skeleton"):
        geometry = ArmGeometry(arm)
    assert geometry.skeleton
    q = np.array([0.7, -1.1])
    placed = dict(geometry.placements(q))
    # joint spheres sit at the joint origins; each link cylinder is centred between joints
    elbow = arm.model.createData()
    pin.forwardKinematics(arm.model, elbow, q)
    tip = arm.frame_placement(q).translation
    assert np.allclose(placed["joint2"][:3, 3], elbow.oMi[2].translation, atol=1e-12)
    assert np.allclose(placed["link2"][:3, 3], 0.5 * (elbow.oMi[2].translation + tip), atol=1e-12)
    # the shipped arm's own primitives are used when they load
    assert not ArmGeometry(Arm.from_robot("two_link_planar", "ee", "xy")).skeleton
