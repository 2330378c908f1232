"""Animations of closed-loop runs (trajopt.plots.animation): frames, ghost, arrows, files.

Oracles: the ghost against an independent Procrustes (scipy's ``Rotation.align_vectors`` and the
closed-form least-squares scale) and against the desired bearings it must reproduce; the arrows
against directions computed from the positions and against the simulator's recorded bearing
error; the files read back with Pillow (GIF), as text (HTML) and with imageio-ffmpeg (MP4).
"""

from __future__ import annotations

import dataclasses
import io
import shutil
import sys

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from trajopt import plots
from trajopt.controllers import BearingGradient
from trajopt.errors import InputError
from trajopt.formation import bearings
from trajopt.plots import animation
from trajopt.scenario import paper, paper_rigid
from trajopt.simulate import Trajectory, simulate

SMALL = {"figsize": (4.0, 2.0), "dpi": 40}  # tiny frames: these tests check content, not looks


@pytest.fixture(scope="module")
def rigid():
    return paper_rigid(0)


@pytest.fixture(scope="module")
def run(rigid):
    return simulate(rigid, BearingGradient(), steps=12)


def synthetic(positions, rotations=None) -> Trajectory:
    """A trajectory through given states (inputs and errors are not looked at by frame_steps)."""
    p = np.asarray(positions, dtype=float)
    K, n = p.shape[0] - 1, p.shape[1]
    R = np.broadcast_to(np.eye(3), (K + 1, n, 3, 3)).copy() if rotations is None else rotations
    edges = np.array([[i, (i + 1) % n] for i in range(n)])
    zeros = np.zeros((K, n, 3))
    return Trajectory(
        scenario="synthetic",
        controller="none",
        step=0.1,
        edges=edges,
        desired_bearings=np.zeros((n, 3)),
        positions=p,
        rotations=R,
        v=zeros,
        omega=zeros,
        bearing_error=np.ones(K + 1),
        energy=np.zeros(K),
        solve_time=np.zeros(K),
        status=np.array(["optimal"] * K),
    )


def moving_then_still(moving: int, still: int) -> Trajectory:
    """Three agents translating at constant speed for ``moving`` steps, then at rest."""
    base = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    shift = np.minimum(np.arange(moving + still + 1), moving)[:, None, None] * [0.01, 0, 0]
    return synthetic(base[None] + shift)


# ------------------------------------------------------------------------------ frame choice
@pytest.mark.parametrize("steps", [0, 1, 5, 119])
def test_every_step_is_a_frame_when_the_run_fits(steps):
    traj = moving_then_still(steps, 0)
    np.testing.assert_array_equal(plots.frame_steps(traj, max_frames=120), np.arange(steps + 1))


@pytest.mark.parametrize(("moving", "still", "max_frames"), [(100, 900, 120), (5, 2000, 7),
                                                            (3000, 0, 120), (10, 10, 20),
                                                            (0, 500, 50), (200, 0, 2)])  # fmt: skip
def test_frame_count_is_exactly_max_frames_with_first_and_last(moving, still, max_frames):
    traj = moving_then_still(moving, still)
    steps = plots.frame_steps(traj, max_frames=max_frames)
    assert len(steps) == max_frames
    assert steps[0] == 0 and steps[-1] == traj.n_steps
    assert np.all(np.diff(steps) >= 1)


def test_frames_follow_the_motion_and_thin_out_in_a_still_tail():
    traj = moving_then_still(100, 900)
    steps = plots.frame_steps(traj, max_frames=120, time_share=0.25)
    in_motion = steps[steps <= 100]
    # (1 - 0.25) of 120 frames follow the motion, plus the time share of the first 10% of the run
    assert len(in_motion) >= 0.75 * 120
    assert np.max(np.diff(in_motion)) <= 2  # about every step while the formation moves
    tail = steps[steps > 100]
    assert 0.2 * 120 <= len(tail) <= 0.3 * 120  # the still tail keeps only the time share
    gaps = np.diff(tail)
    assert gaps.max() - gaps.min() <= 1  # and spreads it evenly


def test_uniform_motion_gives_evenly_spaced_frames():
    steps = plots.frame_steps(moving_then_still(1000, 0), max_frames=101)
    np.testing.assert_array_equal(steps, np.arange(0, 1001, 10))


def test_turning_counts_as_motion():
    """Triads that turn while the agents stand still draw frames (the attitude is half the
    state)."""
    K, n = 400, 3
    angle = np.where(np.arange(K + 1) < 40, np.arange(K + 1), 40) * 0.02
    R = Rotation.from_rotvec(angle[:, None] * [0.0, 0.0, 1.0]).as_matrix()
    R = np.repeat(R[:, None], n, axis=1)
    base = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    steps = plots.frame_steps(synthetic(np.repeat(base[None], K + 1, 0), R), max_frames=60)
    assert np.sum(steps <= 40) >= 0.75 * 60 * 0.9


@pytest.mark.parametrize("bad", [1, 0, -3, 2.5, True, "10"])
def test_bad_max_frames_is_refused(bad):
    with pytest.raises(InputError, match="max_frames"):
        plots.frame_steps(moving_then_still(10, 0), max_frames=bad)


# ----------------------------------------------------------------------------------- the scene
def umeyama_by_scipy(source, target):
    """Best ``target ~ s Q source + t``: scipy's Kabsch rotation, then the least-squares scale."""
    xs, ys = source - source.mean(0), target - target.mean(0)
    rot, _ = Rotation.align_vectors(ys, xs)  # minimises sum |ys - Q xs|^2
    Q = rot.as_matrix()
    s = float(np.sum(ys * (xs @ Q.T)) / np.sum(xs * xs))
    return s, Q, target.mean(0) - s * Q @ source.mean(0)


def test_ghost_is_the_desired_formation_aligned_by_similarity(rigid, run):
    scene = plots.animation_scene(run, rigid, max_frames=7)
    pd, Rd = rigid.target_configuration()
    assert scene.n_frames == 7
    for f, k in enumerate(scene.steps):
        s, Q, t = umeyama_by_scipy(pd, run.positions[k])
        np.testing.assert_allclose(scene.ghost_positions[f], s * pd @ Q.T + t, atol=1e-9)
        np.testing.assert_allclose(scene.ghost_rotations[f], Q @ Rd, atol=1e-9)
        assert scene.ghost_scale[f] == pytest.approx(s, rel=1e-9)
        s2, Q2, t2 = plots.similarity_align(pd, run.positions[k])
        np.testing.assert_allclose(scene.ghost_positions[f], s2 * pd @ Q2.T + t2, atol=1e-12)
        # a similarity keeps every body-frame bearing: the ghost realises the desired ones
        b = bearings(scene.ghost_positions[f], scene.ghost_rotations[f], run.edges)
        np.testing.assert_allclose(b, run.desired_bearings, atol=1e-9)


def test_ghost_comes_from_a_realisation_without_a_desired_configuration(rigid, run):
    bare = dataclasses.replace(rigid, desired_positions=None, desired_rotations=None)
    scene = plots.animation_scene(run, bare, max_frames=4)
    with_target = plots.animation_scene(run, rigid, max_frames=4)
    assert scene.ghost_positions is not None
    for f in range(4):
        b = bearings(scene.ghost_positions[f], scene.ghost_rotations[f], run.edges)
        np.testing.assert_allclose(b, run.desired_bearings, atol=1e-6)
    # a rigid target is unique up to similarity, so the two ghosts coincide
    np.testing.assert_allclose(scene.ghost_positions, with_target.ghost_positions, atol=1e-5)


def test_no_ghost_without_a_scenario_or_when_asked(rigid, run):
    assert plots.animation_scene(run, None, max_frames=3).ghost_positions is None
    assert plots.animation_scene(run, rigid, max_frames=3, ghost=False).ghost_positions is None


@pytest.mark.filterwarnings("ignore::trajopt.scenario.NonRigidWarning")
def test_a_scenario_that_is_not_the_runs_is_refused(run):
    with pytest.raises(InputError, match="not the one of the trajectory"):
        plots.animation_scene(run, paper(0))


def test_bearing_arrows_point_to_the_measured_agent_and_add_up_to_the_error(run):
    scene = plots.animation_scene(run, None, max_frames=6)
    i, j = run.edges[:, 0], run.edges[:, 1]
    for f, k in enumerate(scene.steps):
        p = run.positions[k]
        towards = (p[j] - p[i]) / np.linalg.norm(p[j] - p[i], axis=1, keepdims=True)
        np.testing.assert_allclose(scene.measured[f], towards, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(scene.desired[f], axis=1), 1.0, atol=1e-12)
        gap = scene.measured[f] - scene.desired[f]  # rotations keep |b* - b|
        assert 0.5 * np.sum(gap * gap) == pytest.approx(run.bearing_error[k], rel=1e-10)
    np.testing.assert_array_equal(scene.error, run.bearing_error[scene.steps])


# ------------------------------------------------------------------------------------- drawing
def test_each_drawn_frame_shows_its_step_on_fixed_axes(rigid, run):
    anim = plots.animate(run, rigid, max_frames=5, **SMALL)
    assert isinstance(anim, animation.FuncAnimation)
    scene = anim.scene
    limits = [anim.ax3d.get_xlim(), anim.ax3d.get_ylim(), anim.ax3d.get_zlim()]
    np.testing.assert_allclose(limits, scene.limits)
    drawn = []
    for f in range(scene.n_frames):
        anim.draw(f)
        x, y, z = anim._agents.get_data_3d()
        np.testing.assert_allclose(np.c_[x, y, z], scene.positions[f])
        x, y, z = anim._ghost_agents.get_data_3d()
        np.testing.assert_allclose(np.c_[x, y, z], scene.ghost_positions[f])
        k = int(scene.steps[f])
        assert f"step {k} of {run.n_steps}" in anim.heading.get_text()
        assert f"phi = {run.bearing_error[k]:.2e}" in anim.heading.get_text()
        mx, my = anim._marker.get_data()
        assert (mx[0], my[0]) == pytest.approx((k * run.step, run.bearing_error[k]))
        drawn.append(np.c_[x, y, z])
        again = [anim.ax3d.get_xlim(), anim.ax3d.get_ylim(), anim.ax3d.get_zlim()]
        np.testing.assert_allclose(again, scene.limits)  # no jitter
    points = np.vstack([scene.positions.reshape(-1, 3), np.vstack(drawn)])
    assert np.all(points >= scene.limits[:, 0]) and np.all(points <= scene.limits[:, 1])
    assert anim.ax_error.get_yscale() == "log"


def test_a_frame_drawn_by_hand_survives_rendering(run):
    """Rendering the figure (savefig, canvas.draw) shows the frame drawn last, not frame 0."""
    anim = plots.animate(run, None, max_frames=4, **SMALL)
    anim.draw(2)
    anim.fig.canvas.draw()
    anim.fig.savefig(io.BytesIO(), format="png")
    assert anim.heading.get_text().startswith(f"step {anim.scene.steps[2]} of")


def test_each_frame_is_rendered_once_when_written(run, tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    renders = []
    draw = Figure.draw
    monkeypatch.setattr(Figure, "draw", lambda self, r: renders.append(1) or draw(self, r))
    plots.animate(run, None, path=tmp_path / "a.gif", max_frames=4, **SMALL)
    assert len(renders) == 4


def test_frame_out_of_range_is_refused(run):
    anim = plots.animate(run, None, max_frames=3, **SMALL)
    with pytest.raises(InputError, match="frame 3"):
        anim.draw(3)


# --------------------------------------------------------------------------------------- files
def test_gif_is_a_valid_multi_frame_gif(rigid, run, tmp_path):
    path = plots.animate(run, rigid, path=tmp_path / "sub" / "a.gif", max_frames=5, fps=10, **SMALL)
    assert path == tmp_path / "sub" / "a.gif"
    with Image.open(path) as im:
        assert im.format == "GIF" and im.is_animated
        assert im.n_frames == 5
        assert im.size == (160, 80)
        assert im.info["duration"] == 100  # 1000 ms / 10 fps
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=int)
        im.seek(4)
        last = np.asarray(im.convert("RGB"), dtype=int)
    assert np.any(first != last)
    assert [p.name for p in path.parent.iterdir()] == ["a.gif"]  # no temp file left


def test_html_is_a_self_contained_player_with_every_frame(run, tmp_path):
    path = plots.animate(run, None, path=tmp_path / "a.html", max_frames=4, **SMALL)
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and "<script" in text
    assert "http://" not in text and "https://" not in text  # nothing from the network
    assert text.count("<button") == 9 and 'class="fa' not in text  # buttons labelled as text
    assert text.count("data:image/png;base64,") == 4


def test_mp4_has_every_frame(run, tmp_path):
    ffmpeg = pytest.importorskip("imageio_ffmpeg")
    path = plots.animate(run, None, path=tmp_path / "a.mp4", max_frames=6, fps=6, **SMALL)
    frames, seconds = ffmpeg.count_frames_and_secs(str(path))
    assert frames == 6 and seconds == pytest.approx(1.0, abs=0.01)


def test_mp4_without_ffmpeg_is_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(InputError, match=r"needs ffmpeg \(pip install 'trajopt\[video\]'"):
        plots.animation_path(tmp_path / "a.mp4")


@pytest.mark.parametrize("name", ["a.avi", "a", "a.gif.bak", "a.png"])
def test_an_unknown_suffix_is_refused_naming_it(run, tmp_path, name):
    path = tmp_path / name
    suffix = path.suffix
    with pytest.raises(InputError, match=repr(suffix) if suffix else "no suffix"):
        plots.animate(run, None, path=path, **SMALL)
    assert not path.exists()


def test_an_upper_case_suffix_is_accepted(run, tmp_path):
    path = plots.animate(run, None, path=tmp_path / "A.GIF", max_frames=2, **SMALL)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 2


def test_a_failed_write_leaves_no_file(run, tmp_path, monkeypatch):
    from matplotlib.animation import PillowWriter

    def broken(self):
        raise OSError("disk full")

    monkeypatch.setattr(PillowWriter, "finish", broken)
    with pytest.raises(OSError, match="disk full"):
        plots.animate(run, None, path=tmp_path / "a.gif", max_frames=2, **SMALL)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fps", [0, -1, float("nan"), float("inf"), True, "12"])
def test_bad_fps_is_refused(run, fps):
    with pytest.raises(InputError, match="fps"):
        plots.animate(run, None, fps=fps)


def test_a_written_animation_keeps_its_frame_rate(run, tmp_path):
    anim = plots.animate(run, None, max_frames=3, fps=4, **SMALL)
    path = plots.save_animation(anim, tmp_path / "a.gif")
    with Image.open(path) as im:
        assert im.info["duration"] == 250 and im.n_frames == 3
