"""What the viewer adds to a run: per trial live, and the files it writes.

For the paper's two-link arm and the Panda: the cost of drawing a finished
trial (its path and reference) and recording and sending its animation, the
cost of writing ``viewer.html`` (five trials), and the trial's own simulation
time in the same run, with the ratio viewer / trial; and the time and size
of the trial's GIF (``ilc-pin view --gif``) with its frame count.

``viewer.html`` is recorded in-process (:mod:`ilc_pin.app.static_scene`);
"html, server" is the same page asked of meshcat's server, as it was
written before, for comparison.
"""

from __future__ import annotations

import time
from pathlib import Path

from PIL import Image
from timing import median_iqr

from ilc_pin.app.animation_export import write_animation
from ilc_pin.app.scene_layout import pick_trial
from ilc_pin.app.viewer import RunScene, meshcat_server, replay, write_html
from ilc_pin.experiment.scenario import Scenario
from ilc_pin.experiment.setup import build
from ilc_pin.experiment.trials import TrialRunner


def main() -> None:
    print(
        f"{'scenario':<16} {'trial [s]':>10} {'view/trial [ms]':>16} {'ratio':>7} {'html [s]':>9} "
        f"{'html, server [s]':>17} {'gif [s]':>8} {'frames':>7} {'gif [kB]':>9}"
    )
    for name in ("paper-s1-ks100", "panda-wall"):
        setup = build(Scenario.load(name))
        runner = TrialRunner(setup, "arm")
        start = time.perf_counter()
        rollout = runner(setup.theta0).rollout
        trial_seconds = time.perf_counter() - start
        assert rollout is not None
        with meshcat_server() as vis:
            scene = RunScene(setup, vis)
            samples = []
            for i in range(7):
                start = time.perf_counter()
                scene.add_trial(i, rollout, 7)
                scene.animate(rollout)
                samples.append(time.perf_counter() - start)
        view, spread = median_iqr(samples)
        start = time.perf_counter()
        write_html(setup, [rollout] * 5, "/tmp/ilc-pin-bench-viewer.html")
        html = time.perf_counter() - start
        start = time.perf_counter()
        with meshcat_server() as vis:
            replay(setup, vis, [rollout] * 5, pick_trial(setup, [rollout] * 5, None))
            vis.static_html()
        served = time.perf_counter() - start
        gif = Path(f"/tmp/ilc-pin-bench-{name}.gif")
        start = time.perf_counter()
        write_animation(setup, [rollout], gif, 0)
        gif_seconds = time.perf_counter() - start
        with Image.open(gif) as image:
            frames = image.n_frames
        print(
            f"{name:<16} {trial_seconds:>10.2f} {1e3 * view:>9.1f} ± {1e3 * spread:<4.1f} "
            f"{view / trial_seconds:>7.1%} {html:>9.2f} {served:>17.2f} {gif_seconds:>8.2f} "
            f"{frames:>7} {gif.stat().st_size / 1e3:>9.0f}"
        )


if __name__ == "__main__":
    main()
