"""Figures and video frames: what they show, and that nothing is cut off."""

import numpy as np
import pytest

import mdc_baselines.plotting as plotting
from mdc_baselines.plotting import Trajectory, VideoFrames, arm_points, plot_path, scene_limits
from mdc_env import make_scenario
from mdc_env.obstacles import Bar, Sphere
from mdc_env.scenarios import PAPER_TWO_BARS, PAPER_TWO_BARS_GOAL, PAPER_TWO_BARS_SEARCHED_POSE

SIZE = (320, 240)  # small frames draw fast; the checks do not depend on the size


def _trajectory(obstacles=PAPER_TWO_BARS, firing_module=None, samples=3):
    """The paper_two_bars start pose held for ``samples`` samples; ``firing_module``'s sensor fires in the last."""
    arm = make_scenario("paper_two_bars").arm
    angles = np.repeat(PAPER_TWO_BARS_SEARCHED_POSE[None], samples, axis=0)
    end_effector = np.repeat(arm_points(arm, angles[:1])[0, -1][None], samples, axis=0)
    proximity = np.zeros((samples, arm.num_modules), dtype=bool)
    if firing_module is not None:
        proximity[-1, firing_module] = True
    times = np.arange(samples) * 0.1
    return Trajectory(times, angles, end_effector, PAPER_TWO_BARS_GOAL.copy(), arm, obstacles, "test", proximity)


def _patch(frame, column, row, half=2):
    r, c = int(round(row)), int(round(column))
    return frame[r - half : r + half + 1, c - half : c + half + 1].reshape(-1, 3).astype(int)


def test_video_frames_show_the_goal_marker_where_the_goal_projects():
    frames = VideoFrames(_trajectory(), SIZE)
    frame = frames.draw(0)
    patch = _patch(frame, *frames.pixel(PAPER_TWO_BARS_GOAL))
    green = (patch[:, 1] > 100) & (patch[:, 0] < 60) & (patch[:, 2] < 60)
    assert green.any()
    elsewhere = (frame[..., 1] > 100) & (frame[..., 0] < 60) & (frame[..., 2] < 60)
    assert elsewhere.sum() < 0.01 * frame.shape[0] * frame.shape[1]  # a marker, not a green picture


def test_video_frames_highlight_the_link_and_shell_of_a_module_whose_sensor_fires():
    traj = _trajectory(firing_module=1)
    frames = VideoFrames(traj, SIZE)
    joints = arm_points(traj.arm, traj.angles[0])
    middle = frames.pixel((joints[1] + joints[2]) / 2)
    quiet, firing = frames.draw(0), frames.draw(2)

    def red(pixels):
        return (pixels[..., 0] > 200) & (pixels[..., 1] < 90) & (pixels[..., 2] < 90)

    assert red(_patch(firing, *middle, half=1)).any() and not red(_patch(quiet, *middle, half=1)).any()

    # The shell: far more pixels turn redder than the link's own line covers.
    quiet, firing = quiet.astype(int), firing.astype(int)
    redder = (firing[..., 0] - firing[..., 1]) - (quiet[..., 0] - quiet[..., 1]) > 20
    assert redder.sum() > 300
    assert frames.firing_modules(2) == [1] and frames.firing_modules(0) == []


def test_video_caption_gives_the_time_in_s_and_the_distance_to_goal_in_mm():
    traj = _trajectory(firing_module=3)
    frames = VideoFrames(traj, SIZE)
    distance = np.linalg.norm(traj.goal - traj.end_effector[2]) * 1000
    caption = frames.caption(2)
    assert "t =   0.2 s" in caption and f"distance to goal {distance:6.1f} mm" in caption
    assert "sensing: module_3" in caption and "sensing: none" in frames.caption(0)


@pytest.mark.parametrize("size", [(320, 240), (201, 333), (640, 480)])
def test_video_frames_have_exactly_the_asked_size(size):
    assert VideoFrames(_trajectory(), size).draw(0).shape == (size[1], size[0], 3)


def test_write_trajectory_video_keeps_every_kth_sample_in_real_time(tmp_path):
    import imageio.v3 as iio

    path, count = plotting.write_trajectory_video(_trajectory(samples=5), tmp_path / "v.gif", every=2, size=SIZE)
    assert count == 3 and iio.improps(path).shape == (3, SIZE[1], SIZE[0], 3)
    assert iio.immeta(path)["duration"] == pytest.approx(200, abs=10)  # ms: 2 samples of 0.1 s


def _limits_of_path_plot(traj, tmp_path, monkeypatch):
    figures = []
    monkeypatch.setattr(plotting, "_save", lambda fig, path: figures.append(fig) or path)
    plot_path(traj, tmp_path / "p.png")
    ax = figures[0].axes[0]
    return np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()]), ax


@pytest.mark.parametrize(
    "obstacles",
    [PAPER_TWO_BARS, (Bar((-0.6, 0.0, 0.1), (-0.6, 0.5, 0.1), radius=0.02), Sphere((0.3, -0.4, 0.9), radius=0.05))],
)
def test_path_plot_limits_hold_every_obstacle_and_the_legend_names_them(tmp_path, monkeypatch, obstacles):
    limits, ax = _limits_of_path_plot(_trajectory(obstacles), tmp_path, monkeypatch)
    for ob in obstacles:
        for point in (np.array(ob.start), np.array(ob.end)):
            low, high = (point - ob.radius) * 1000, (point + ob.radius) * 1000
            assert np.all(limits[:, 0] <= low + 1e-9) and np.all(high <= limits[:, 1] + 1e-9)
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    assert "obstacle bar" in labels
    assert ("obstacle sphere" in labels) == any(isinstance(ob, Sphere) for ob in obstacles)


def test_scene_limits_are_cubes_around_arm_goal_and_obstacles():
    limits = scene_limits(_trajectory())
    spans = limits[:, 1] - limits[:, 0]
    np.testing.assert_allclose(spans, spans[0])
    assert limits[0, 0] <= -210.0  # the bar at x = -200 mm, radius 10 mm


def _summary_figure(traj, tmp_path, monkeypatch):
    figures = []
    monkeypatch.setattr(plotting, "_save", lambda fig, path: figures.append(fig) or path)
    plotting.plot_summary(traj, tmp_path / "s.png")
    return figures[0]


@pytest.mark.parametrize("firing_module", [None, 2])
def test_the_angles_time_axis_explains_the_bands_only_when_a_sensor_fired(tmp_path, monkeypatch, firing_module):
    figure = _summary_figure(_trajectory(firing_module=firing_module), tmp_path, monkeypatch)
    theta_y = next(ax for ax in figure.axes if ax.get_ylabel() == "θy (deg)")
    assert ("pale band" in theta_y.get_xlabel()) == (firing_module is not None)


def test_the_module_legend_sits_above_the_angle_curves_not_on_them(tmp_path, monkeypatch):
    figure = _summary_figure(_trajectory(), tmp_path, monkeypatch)
    theta_x = next(ax for ax in figure.axes if ax.get_ylabel() == "θx (deg)")
    figure.canvas.draw()
    legend = theta_x.get_legend().get_window_extent()
    assert legend.y0 >= theta_x.get_window_extent().y1 - 1  # pixels: wholly above the axes
