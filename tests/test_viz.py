"""The Meshcat viewer, checked in a real headless Chromium: the static HTML and the live page.

Chromium comes from Debian's ``chromium`` package (``make test`` installs it);
the test fails rather than skips without it, so CI always runs it. Also the
GIF export, and that ``ilc-pin view`` leaves no Meshcat server behind.
"""

from __future__ import annotations

import base64
import os
import re
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import replace
from pathlib import Path

import meshcat
import meshcat.geometry as mg
import numpy as np
import pinocchio as pin
import pytest
import umsgpack
from PIL import Image, ImageSequence

from ilc_pin import Arm
from ilc_pin.app import static_scene
from ilc_pin.app.cli import main
from ilc_pin.app.outputs import write_outputs
from ilc_pin.app.scene_layout import frame_scene, joint_positions
from ilc_pin.app.static_scene import SceneRecorder, packed
from ilc_pin.app.viewer import (
    ArmGeometry,
    RunScene,
    meshcat_server,
    quaternion,
    replay,
    write_html,
)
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


def red(image: np.ndarray) -> np.ndarray:
    """Mask of the force arrow's red (214, 39, 40); nothing else in the scenes is red."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (r > 150) & (g < 90) & (b < 90)


def grid(image: np.ndarray) -> np.ndarray:
    """Mask of the floor grid's grey (176, 176, 176): where it falls shows where the camera is."""
    return (np.abs(image - 176) < 20).all(axis=-1) & (np.ptp(image, axis=-1) < 10)


def visible_grid_overlap(first: np.ndarray, second: np.ndarray) -> tuple[float, int]:
    """How alike the floor grid falls in two screenshots, where neither hides it; and its pixels.

    The arm, the paths, the field and the static page's caption box hide parts of the grid
    that differ between the pages and along the animation: they are left out (with 2 px
    around them), in both. The same camera then gives 1; a camera 2 px off gives about 0.17.
    """
    hidden = np.zeros(first.shape[:2], dtype=bool)
    for image in (first, second):
        hidden |= np.ptp(image, axis=-1) > 40  # coloured: the arm, the paths, the field
        hidden |= image.max(axis=-1) < 120  # dark: text, the base's shadow
        hidden |= image.min(axis=-1) > 245  # white: the caption's box
    for axis in (0, 1):
        for _ in range(2):  # 2 px
            hidden = hidden | np.roll(hidden, 1, axis) | np.roll(hidden, -1, axis)
    a, b = grid(first) & ~hidden, grid(second) & ~hidden
    return float((a & b).sum() / max((a | b).sum(), 1)), int(a.sum())


def scene_commands(html: Path) -> list[dict]:
    """The Meshcat commands a static viewer page replays, decoded."""
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html.read_text())
    return [umsgpack.unpackb(base64.b64decode(blob)) for blob in blobs]


def camera(commands: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """World position of the camera relative to the point it orbits, and that point."""
    placed = [
        c["value"]
        for c in commands
        if c["type"] == "set_property" and c["path"] == "/Cameras/default/rotated/<object>"
    ]
    assert len(placed) == 1, placed  # the camera is placed once: no race between two positions
    x, y, z = placed[0]  # the camera's frame is y-up: world (x, y, z) is (x, z, −y) there
    shift = [c for c in commands if c["type"] == "set_transform" and c["path"] == "/meshcat"]
    matrix = np.array(shift[-1]["matrix"]).reshape(4, 4).T  # three.js stores columns
    return np.array([x, -z, y]), -matrix[:3, 3]


def tracks(commands: list[dict]) -> tuple[float, dict[tuple[str, str], np.ndarray]]:
    """The animation's frame rate and its keyed values by (node, property)."""
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    clips = animation["animations"]
    values = {
        (clip["path"], track["name"]): np.array([key["value"] for key in track["keys"]])
        for clip in clips
        for track in clip["clip"]["tracks"]
    }
    return clips[0]["clip"]["fps"], values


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
    # the animated trial 1 touches nothing after its first 50 ms: no force arrow
    assert red(b).sum() < 10  # (a stray anti-aliased pixel or two)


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
    before = sorted(p.stat().st_mtime_ns for p in (paper_run / "trials").iterdir())
    out = tmp_path / "trial2.html"
    assert main(["view", str(paper_run), "--trial", "2", "--html", str(out)]) == 0
    assert out.stat().st_size > 100_000
    assert sorted(p.stat().st_mtime_ns for p in (paper_run / "trials").iterdir()) == before
    assert "paper-s1-ks100: trial 2 animated" in out.read_text()  # the page's legend
    assert main(["view", str(paper_run), "--trial", "9", "--html", str(out)]) == 2
    assert main(["view", str(paper_run), "--trial", "0", "--html", str(out)]) == 2


def test_each_trial_is_its_own_scene_node_numbered_from_one(paper_run: Path) -> None:
    commands = scene_commands(paper_run / "viewer.html")
    drawn = {c["path"] for c in commands if c["type"] == "set_object"}
    assert {"/meshcat/trials/trial 1/path", "/meshcat/trials/trial 2/path"} <= drawn
    assert "/meshcat/trials/trial 1/reference" in drawn
    assert not any("trial 0" in path or "trial 3" in path for path in drawn)
    assert "trial 1 (the best) animated" in (paper_run / "viewer.html").read_text()


def test_commands_are_packed_into_the_bytes_meshcat_packs(paper_run: Path) -> None:
    """msgpack's C packer gives umsgpack's bytes for every command of a replay, arrays included."""
    scenario, _, rollouts = load_results(paper_run)
    commands: list = []

    class Kept:
        def send(self, command) -> None:  # noqa: ANN001
            commands.append(command.lower())

    replay(build(scenario), meshcat.Visualizer(window=Kept()), rollouts, 1)
    kinds = {c["type"] for c in commands}
    assert {"set_object", "set_transform", "set_property", "set_animation"} <= kinds

    def arrays(value) -> int:  # noqa: ANN001 - the typed arrays a lowered command holds
        if isinstance(value, umsgpack.Ext):
            return 1
        if isinstance(value, dict):
            return sum(arrays(v) for v in value.values())
        return sum(arrays(v) for v in value) if isinstance(value, (list, tuple)) else 0

    assert sum(arrays(c) for c in commands) >= 2 * len(rollouts)  # each path and reference
    for command in commands:
        assert packed(command) == umsgpack.packb(command), command["path"]


@pytest.mark.parametrize("packer", ["msgpack", "umsgpack alone"])
def test_the_recorded_page_is_the_page_of_meshcats_server(
    paper_run: Path, tmp_path: Path, packer: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``viewer.html`` is recorded without a server: the server's page, byte for byte.

    The recorder packs with msgpack, and with umsgpack where msgpack is not installed.

    One replay sends each command to meshcat's own server (a subprocess) and
    to the in-process recorder alike (the geometries' UUIDs are then the
    same); both are asked for their page. A property on an object that is
    then set anew, and a deleted node, exercise the tree's rules beyond the
    replay.
    """
    if packer != "msgpack":
        monkeypatch.setattr(static_scene, "msgpack", None)
    scenario, _, rollouts = load_results(paper_run)
    setup = build(scenario)
    recorder = SceneRecorder()
    with meshcat_server() as served:

        class Both:
            def send(self, command) -> None:  # noqa: ANN001
                served.window.send(command)
                recorder.send(command)

        vis = meshcat.Visualizer(window=Both())
        replay(setup, vis, rollouts, 1)
        vis["extra"].set_object(mg.Sphere(0.1))
        vis["extra"].set_property("visible", False)
        vis["extra"].set_object(mg.Box([0.1, 0.2, 0.3]))  # drops the property, as the server does
        vis["trials/trial 1"].delete()
        expected = served.static_html()
    page = recorder.get_scene()
    assert page == expected
    (tmp_path / "page.html").write_text(page)
    paths = [(c["type"], c["path"]) for c in scene_commands(tmp_path / "page.html")]
    assert ("set_object", "/meshcat/extra") in paths  # the box, set last
    assert ("set_property", "/meshcat/extra") not in paths  # went with the sphere
    assert not [p for _, p in paths if p.startswith("/meshcat/trials/trial 1")]  # deleted
    assert [p for _, p in paths if p.startswith("/meshcat/trials/trial 2")]


def test_the_page_is_written_in_pieces_that_make_the_recorded_page_and_its_legend(
    paper_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scenario, _, rollouts = load_results(paper_run)
    setup = build(scenario)
    recorders: list[SceneRecorder] = []

    def recorder() -> SceneRecorder:
        recorders.append(SceneRecorder())
        return recorders[-1]

    monkeypatch.setattr("ilc_pin.app.viewer.SceneRecorder", recorder)
    written = write_html(setup, rollouts, tmp_path / "page.html").read_text()
    whole = recorders[0].get_scene()  # the page as one text, as meshcat's server writes it
    legend = re.search(r'<div id="ilc-pin-legend"[^>]*>[^<]*</div>\n', written)
    assert legend is not None and "trial" in legend.group()
    assert written == whole.replace("</body>", legend.group() + "</body>", 1)
    assert written.count("</body>") == 1 and written.index(legend.group()) > written.index("viewer")
    pieces = list(recorders[0].page())
    script = (Path(static_scene.VIEWER_ROOT) / "main.min.js").read_bytes()
    assert b"".join(pieces).decode() == whole
    assert max(pieces, key=len) == script  # the rest command by command: never the whole page


def test_planar_camera_looks_straight_down_onto_the_task_plane(paper_run: Path) -> None:
    scenario, _, rollouts = load_results(paper_run)
    setup = build(scenario)
    eye, centre = camera(scene_commands(paper_run / "viewer.html"))
    tilt = np.degrees(np.arccos(eye[2] / np.linalg.norm(eye)))
    assert tilt < 0.1  # along the plane's normal, +z
    plane_height = setup.arm.frame_placement(setup.q0).translation[2]
    assert centre[2] == pytest.approx(plane_height, abs=1e-9)  # looking at the plane itself
    # framed on the arm and the paths: all of them within the view, none of it tiny
    half_view = np.linalg.norm(eye) * np.tan(np.radians(37.5))  # Meshcat's 75° field of view
    base = joint_positions(setup.arm, setup.q0)[0, :2]
    paths = np.vstack([r.x + setup.arm.task_position(setup.q0) for r in rollouts])
    for point in [base, *paths[:: len(paths) // 50]]:
        assert np.all(np.abs(point - centre[:2]) < half_view)
    assert np.ptp(paths[:, 1]) > 0.5 * half_view


def test_the_camera_frames_feasible_trials_not_a_failed_one_far_off(paper_run: Path) -> None:
    scenario, _, rollouts = load_results(paper_run)
    setup = build(scenario)
    wild = replace(rollouts[0], x=rollouts[0].x * 20.0, status="failed", reason="diverged")
    alone, with_wild = frame_scene(setup, rollouts), frame_scene(setup, [wild, *rollouts])
    framed = frame_scene(setup, [r for r in [wild, *rollouts] if not r.failed])
    assert with_wild.extent > 5 * alone.extent  # framing every path would be dominated by it
    assert framed.extent == alone.extent and np.allclose(framed.eye, alone.eye)


def test_three_d_tasks_keep_an_oblique_view() -> None:
    framing = frame_scene(build(Scenario.load("panda-wall")))
    down = np.degrees(np.arccos(-framing.view_direction[2]))
    assert 25.0 < down < 70.0


def test_keyed_rotations_are_meshcats_quaternions() -> None:
    """The closed form gives Meshcat's eigenvector quaternion: random rotations and half turns."""
    from meshcat.animation import js_quaternion

    rng = np.random.default_rng(3)
    rotations = [pin.Quaternion(q / np.linalg.norm(q)).matrix() for q in rng.normal(size=(50, 4))]
    rotations += [pin.AngleAxis(np.pi, axis).matrix() for axis in np.eye(3)]  # w = 0
    rotations.append(np.eye(3))
    for rotation in rotations:
        ours, theirs = np.array(quaternion(rotation)), np.array(js_quaternion(np.block(
            [[rotation, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]
        )))  # fmt: skip
        assert ours[3] >= 0.0 and np.linalg.norm(ours) == pytest.approx(1.0, abs=1e-14)
        if abs(ours[3]) > 1e-9:
            np.testing.assert_allclose(ours, theirs, atol=1e-14)
        else:  # a half turn: q and −q are the same rotation, either may come
            np.testing.assert_allclose(ours, theirs * np.sign(ours @ theirs), atol=1e-14)
        np.testing.assert_allclose(
            pin.Quaternion(ours[3], *ours[:3]).matrix(), rotation, atol=1e-14
        )


def test_force_arrow_is_keyed_visible_exactly_while_there_is_a_force(paper_run: Path) -> None:
    """In viewer.html: hidden at zero force, else at least a visible length, along the force."""
    scenario, _, rollouts = load_results(paper_run)
    best = rollouts[0]  # trial 1: pushed out of the field in its first 50 ms
    commands = scene_commands(paper_run / "viewer.html")
    eye, _ = camera(commands)
    view_height = 2 * np.linalg.norm(eye) * np.tan(np.radians(37.5))
    fps, keyed = tracks(commands)
    frames = len(keyed[("/meshcat/force", ".scale")])
    rows = np.searchsorted(best.t, np.arange(frames) / fps).clip(0, len(best.t) - 1)
    force = best.f_ext[rows]
    pushed = np.linalg.norm(force, axis=1) > 0
    assert 0 < pushed.sum() < frames
    shown = keyed[("/meshcat/force", ".scale")][:, 0] > 0.5
    assert np.array_equal(shown, pushed)
    length = (
        keyed[("/meshcat/force/shaft", ".scale")][:, 1]
        + keyed[("/meshcat/force/head", ".scale")][:, 1]
    )
    assert np.all(length[pushed] > 0.02 * view_height)
    assert np.all(length[pushed] < 0.5 * view_height)
    for k in np.nonzero(pushed)[0]:
        x, y, z, w = keyed[("/meshcat/force", ".quaternion")][k]
        along = pin.Quaternion(w, x, y, z).matrix() @ np.array([0.0, 1.0, 0.0])
        assert np.allclose(along[:2], force[k] / np.linalg.norm(force[k]), atol=1e-6)


def test_force_arrow_is_on_screen_while_the_arm_is_pushed(paper_run: Path, tmp_path: Path) -> None:
    scenario, _, rollouts = load_results(paper_run)
    pushed_trial = rollouts[1]  # trial 2 enters the field for good after ~1.5 s
    window = (pushed_trial.t > 1.8) & (pushed_trial.t < 3.2)
    assert np.all(np.linalg.norm(pushed_trial.f_ext[window], axis=1) > 0)
    html = write_html(build(scenario), rollouts, tmp_path / "trial2.html", trial=1)
    png = tmp_path / "pushed.png"
    assert javascript_errors(browse(html.as_uri(), png, 2500)) == []
    assert red(pixels(png)).sum() > 60


def test_core_library_does_not_import_meshcat_matplotlib_or_scipy() -> None:
    """None of them is needed before a figure, a viewer or a first build (scipy: 0.2 s a start)."""
    code = (
        "import ilc_pin, ilc_pin.experiment.run, ilc_pin.app.cli, sys; "
        "print('meshcat' in sys.modules, 'matplotlib' in sys.modules, 'scipy' in sys.modules)"
    )
    out = subprocess.run(
        [__import__("sys").executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False False False"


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


# ---------------------------------------------------------------------- GIF and MP4


def gif_frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as image:
        return [np.asarray(f.convert("RGB")).astype(int) for f in ImageSequence.Iterator(image)]


def test_gif_export_animates_the_chosen_trial_with_its_force_arrow(
    paper_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "trial2.gif"
    assert main(["view", str(paper_run), "--trial", "2", "--gif", str(out)]) == 0
    frames = gif_frames(out)
    with Image.open(out) as image:
        assert image.size == (640, 480)
        duration = image.info["duration"]
    _, _, rollouts = load_results(paper_run)
    seconds = rollouts[1].t[-1]
    assert len(frames) == int(seconds * 12) + 1  # 12 frames per second of the 4 s trial
    assert 70 <= duration <= 90  # ms: played in real time
    assert np.mean(np.any(frames[0] != frames[-1], axis=-1)) > 0.002  # the arm moved
    # trial 2 is pushed at its start, not at 0.5 s, and for good from ~1.5 s
    assert red(frames[0]).sum() > 100
    assert red(frames[6]).sum() == 0
    assert red(frames[30]).sum() > 20


@pytest.mark.parametrize(
    "name, message",
    [
        ("out.png", "written as .gif or .mp4"),
        ("no-such-folder/out.gif", "there is no folder"),
        ("folder.gif/", "is a folder"),
    ],
)
def test_gif_export_refuses_a_bad_path_in_one_line(
    paper_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, message: str
) -> None:
    out = tmp_path / name
    if name.endswith("/"):
        out.mkdir()
    assert main(["view", str(paper_run), "--gif", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


@pytest.mark.parametrize(
    "option, missing, hint",
    [("--mp4", "imageio_ffmpeg", "pip install imageio-ffmpeg"), ("--gif", "imageio.v3", "[plots]")],
)
def test_animation_export_names_the_missing_package(
    paper_run: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    option: str,
    missing: str,
    hint: str,
) -> None:
    monkeypatch.setitem(sys.modules, missing, None)  # import fails as if not installed
    out = tmp_path / f"out.{option[2:]}"
    assert main(["view", str(paper_run), option, str(out)]) == 2
    err = capsys.readouterr().err
    assert hint in err and err.count("\n") == 1, err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_mp4_export_when_imageio_ffmpeg_is_installed(paper_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v3 as iio

    out = tmp_path / "trial1.mp4"
    assert main(["view", str(paper_run), "--mp4", str(out)]) == 0
    video = iio.imread(out, plugin="FFMPEG", index=None)
    assert video.shape[0] == 49 and video.shape[1:3] == (480, 640)


# ---------------------------------------------------------------------- the live command


def children(pid: int) -> set[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # it ended meanwhile
        if int(fields[1]) == pid:
            found.add(int(stat.parent.name))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def listeners(port: int) -> set[int]:
    """Processes with a socket listening on TCP ``port`` (from /proc).

    Other tests and other people's runs start Meshcat servers too, on the
    first free port from 7000: a freed port may be someone else's a moment
    later, so who holds it is what counts.
    """
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for row in Path(table).read_text().splitlines()[1:]:
            fields = row.split()
            if int(fields[1].rsplit(":", 1)[1], 16) == port and fields[3] == "0A":  # LISTEN
                inodes.add(f"socket:[{fields[9]}]")
    holders = set()
    for fd in Path("/proc").glob("[0-9]*/fd/*"):
        try:
            if os.readlink(fd) in inodes:
                holders.add(int(fd.parts[2]))
        except OSError:
            continue  # closed or ended meanwhile
    return holders


AS_FROM_A_TERMINAL = (
    "import runpy, signal, sys; "
    "signal.signal(signal.SIGINT, signal.default_int_handler); "
    "signal.signal(signal.SIGTERM, signal.SIG_DFL); signal.signal(signal.SIGHUP, signal.SIG_DFL); "
    "runpy.run_module('ilc_pin', run_name='__main__', alter_sys=True)"
)
"""``python -m ilc_pin`` with the signal dispositions of a terminal (a runner may ignore some)."""


def start_live_view(folder: Path) -> tuple[subprocess.Popen, str]:
    """``python -m ilc_pin view FOLDER`` serving its page; returns it and the page's URL."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    command = [sys.executable, "-c", AS_FROM_A_TERMINAL, "view", str(folder)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    assert process.stdout is not None
    with selectors.DefaultSelector() as selector:
        selector.register(process.stdout, selectors.EVENT_READ)
        if not selector.select(timeout=60):
            process.kill()
            raise AssertionError("ilc-pin view printed no URL in 60 s")
    line = process.stdout.readline().decode()
    match = re.search(r"http://127\.0\.0\.1:\d+/static/", line)
    assert match, (line, process.stderr.read().decode() if process.poll() is not None else "")
    with urllib.request.urlopen(match.group(0), timeout=10) as page:
        assert page.status == 200
    return process, match.group(0)


def assert_stops_cleanly(process: subprocess.Popen, url: str, stop: signal.Signals) -> None:
    """Stop ``process`` with ``stop``: it ends at once, and its server and port with it."""
    servers = children(process.pid)
    port = int(re.search(r":(\d+)/", url).group(1))  # type: ignore[union-attr]
    held = listeners(port)
    assert held and held <= servers  # meshcat's server serves the page
    ours = servers | {process.pid}
    try:
        process.send_signal(stop)
        _, err = process.communicate(timeout=10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and (any(map(alive, ours)) or listeners(port) & ours):
            time.sleep(0.1)
        assert not any(map(alive, servers)), "the meshcat server outlived ilc-pin view"
        assert not listeners(port) & ours, f"port {port} is still held"
        assert process.returncode == 0, err.decode()  # a clean exit, not killed by the signal
    finally:  # a failed check leaves nothing running either
        process.kill()
        for pid in filter(alive, servers):
            if b"meshcat" in Path(f"/proc/{pid}/cmdline").read_bytes():  # not a reused pid
                os.kill(pid, signal.SIGKILL)


def test_live_view_is_framed_like_viewer_html_and_sigterm_stops_its_server(
    paper_run: Path, tmp_path: Path
) -> None:
    process, url = start_live_view(paper_run)
    try:
        live, static = tmp_path / "live.png", tmp_path / "static.png"
        browse((paper_run / "viewer.html").as_uri(), static, 3000)
        for budget in (3000, 8000):  # on a loaded machine the live scene can still be arriving
            assert javascript_errors(browse(url, live, budget)) == []
            overlap, seen = visible_grid_overlap(pixels(live), pixels(static))
            if overlap > 0.8:
                break
        assert seen > 2000
        assert overlap > 0.8  # the same camera: the grid falls alike
        assert orange(pixels(live)).sum() > 2000  # the arm fills the view, not a speck
    finally:
        if process.poll() is None:
            assert_stops_cleanly(process, url, signal.SIGTERM)


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGHUP])
def test_live_view_leaves_no_server_after_ctrl_c_or_a_hangup(
    paper_run: Path, stop: signal.Signals
) -> None:
    process, url = start_live_view(paper_run)
    assert_stops_cleanly(process, url, stop)


def test_meshcat_server_is_stopped_when_the_block_raises() -> None:
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with pytest.raises(RuntimeError), meshcat_server() as vis:
            server = vis.window.server_proc
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
            raise RuntimeError("boom")
        assert server.poll() is not None
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the default is put back
    finally:
        signal.signal(signal.SIGTERM, previous)
