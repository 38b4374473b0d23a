"""Pictures: colour maps, track overlays, trajectory plots and MP4 files read back."""

import imageio.v3 as iio
import numpy as np
import pytest

from d4rt.viz import colorize, draw_tracks, plot_trajectory, write_mp4, write_png


def test_colorize_is_monotone_in_brightness_and_handles_nan():
    values = np.linspace(1, 10, 50)
    rgb = colorize(values, 1, 10, invert=True).astype(float)
    luma = rgb @ [0.299, 0.587, 0.114]
    assert (np.diff(luma) < 0).all()  # near (small) values are bright
    out = colorize(np.array([1.0, np.nan, 2.0]))
    assert out.dtype == np.uint8 and (out[1] == 0).all()
    assert (colorize(np.full(4, np.nan)) == 0).all()


def test_draw_tracks_marks_visible_points_only():
    video = np.zeros((2, 20, 30, 3), np.uint8)
    uv = np.array([[[5.5, 5.5], [20.0, 10.0]]])
    out = np.stack(list(draw_tracks(video, uv, np.array([[1.0, 0.0]]), radius=1)))
    assert out[0, 5, 5].any()
    # occluded in frame 1: a faded segment and a hollow ring, dimmer than the visible dot
    assert out[1].any() and out[1].max() < out[0].max()


def test_draw_tracks_draws_at_most_max_tracks():
    video = np.zeros((1, 40, 40, 3), np.uint8)
    uv = np.stack(np.meshgrid(np.arange(10) * 4 + 2.0, np.arange(10) * 4 + 2.0), -1).reshape(-1, 1, 2)
    few = next(draw_tracks(video, uv, np.ones((100, 1)), max_tracks=9, radius=1))
    assert 9 <= (few.sum(-1) > 0).sum() <= 9 * 9  # all 100 would light >= 100 pixels


def test_trajectory_plot_and_png(tmp_path):
    c2w = np.tile(np.eye(4), (5, 1, 1))
    c2w[:, 0, 3] = np.arange(5)
    image = plot_trajectory(c2w, size=128, reference=c2w)
    assert image.shape == (128, 128, 3) and (image != 255).any()
    path = write_png(tmp_path / "a" / "t.png", image)
    np.testing.assert_array_equal(iio.imread(path), image)


def test_mp4_round_trip(tmp_path):
    frames = np.zeros((6, 33, 47, 3), np.uint8)
    frames[:, :, :20] = 200
    path = write_mp4(tmp_path / "v.mp4", frames, fps=5)
    back = np.stack(list(iio.imiter(path)))
    assert back.shape == (6, 34, 48, 3)  # odd sizes padded to even
    assert abs(float(back[:, :, :15].mean()) - 200) < 8 and float(back[:, :, 25:].mean()) < 8
    with pytest.raises(ValueError, match=r"\(T, H, W, 3\)"):
        write_mp4(tmp_path / "bad.mp4", np.zeros((4, 4, 3), np.uint8))
