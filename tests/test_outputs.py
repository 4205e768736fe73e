"""What a scenario run leaves for people to open (issue 17): an H.264 / yuv420p video (the
browser test plays one), a light run folder by default (lossless session frames only on
request), force.png over time with the task phases and the truth drawn above the tracked
trace, and a progress callback that counts tasks."""

from __future__ import annotations

import re
import subprocess
import textwrap

import numpy as np
import pytest

from ufsmm_sim.scenario import _phase_spans, force_figure, run_scenario
from ufsmm_sim.scenario_spec import load_scenario
from ufsmm_sim.sinks import ForceStats

PUSH = """\
schema_version: 1
name: short_push
robot: 3
seed: 0
duration_s: 20
threshold_uN: 3.0
start_pose: {x_um: 0, y_um: -1200, theta_deg: 0}
parts:
  - {name: P, shape: square, size_um: [150], pose: {x_um: 0, y_um: 0, theta_deg: 0}}
tasks:
  - {push: P, to: {x_um: 0, y_um: 400}, tolerance_um: 50}
"""


def _folder_bytes(path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("outputs")
    (d / "s.yaml").write_text(textwrap.dedent(PUSH))
    sc = load_scenario(d / "s.yaml")
    calls = []
    res = run_scenario(sc, d / "out", progress=lambda *a: calls.append(a))
    return sc, res, calls


def test_video_is_h264_yuv420p(run):
    from ufsmm_sim.video import ffmpeg_exe

    _, res, _ = run
    info = subprocess.run(
        [ffmpeg_exe(), "-hide_banner", "-i", str(res.out_dir / "video.mp4")],
        capture_output=True,
        text=True,
    ).stderr
    stream = next(line for line in info.splitlines() if "Video:" in line)
    assert re.search(r"Video: h264\b", stream) and "yuv420p" in stream, stream


def test_run_folder_is_light_by_default(run, tmp_path):
    """Every frame's data is in the session's frames.csv, but no image: the folder of a run
    is a few MB (the first wave's square assembly folder was ~150 MB of PNGs)."""
    sc, res, _ = run
    assert res.summary["frames"] > 100
    assert not any((res.out_dir / "session" / "frames").glob("*.png"))
    assert _folder_bytes(res.out_dir) < 5e6
    rows = (res.out_dir / "session" / "frames.csv").read_text().splitlines()
    assert len(rows) - 1 == res.summary["frames"]
    # on request: lossless full frames every 16th frame
    short = run_scenario(sc, tmp_path / "frames", max_frames=40, session_frames=True)
    pngs = sorted((short.out_dir / "session" / "frames").glob("*.png"))
    assert len(pngs) == len(range(0, 40, 16))


def test_progress_counts_tasks(run):
    _, res, calls = run
    t, phase, fmax, done, total = calls[-1]
    assert total == 1 and done == 1 and res.summary["tasks_done"] == 1
    assert [c[3] for c in calls] == sorted(c[3] for c in calls)  # never goes back
    assert calls[0][3] == 0 and t == pytest.approx(res.summary["sim_time_s"], abs=0.05)


def test_force_figure_is_over_time_with_phases_and_truth_on_top():
    stats = ForceStats(3e-6, "magnitude", has_truth=True)
    phases = ["baseline"] * 5 + ["task 1/2 A: approach"] * 40 + ["task 1/2 A: push"] * 40
    phases += ["task 2/2 B: approach"] * 35
    for i, ph in enumerate(phases):
        stats.t_s.append(i * 0.025)
        stats.tracked_N.append(1e-6)
        stats.true_N.append(1.1e-6)
        stats.phases.append(ph)
        stats.ok.append(True)
    spans = _phase_spans(np.array(stats.t_s), stats.phases)
    assert [s[2] for s in spans] == ["task 1/2 A", "task 2/2 B"]
    assert spans[0][1] == pytest.approx(84 * 0.025) and spans[1][0] == pytest.approx(85 * 0.025)

    class _Sc:
        name, threshold_axis = "demo", "magnitude"

    fig = force_figure(stats, _Sc())
    ax = fig.axes[0]
    assert ax.get_xlabel() == "time (s)"
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert lines["twin truth"].get_zorder() > lines["tracked (vision)"].get_zorder()
    assert ax.get_xlim() == pytest.approx((0.0, (len(phases) - 1) * 0.025))
