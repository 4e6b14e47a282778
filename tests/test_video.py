"""carbc.reports.video: the action overlay and the atomic .mp4/.gif writer, on real CarRacing frames."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from carbc.reports.video import EXPERT_COLOUR, POLICY_COLOUR, overlay, write_video

SEED = 1000  # not a course seed
SCALE = 4
N_FRAMES = 10


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    """Ten distinct raw frames of a real episode (uint8 [96, 96, 3])."""
    env = gym.make("CarRacing-v3")
    frame, _ = env.reset(seed=SEED)
    out = [frame]
    for _ in range(N_FRAMES - 1):
        frame, *_ = env.step(np.array([0.0, 0.5, 0.0], dtype=np.float32))
        out.append(frame)
    env.close()
    # Stamp each frame so no two are identical (Pillow merges identical consecutive GIF frames).
    for i, f in enumerate(out):
        f[:4, :4] = 20 * i
    return out


@pytest.fixture
def pil():
    return pytest.importorskip("PIL")


def _mask(image: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    return (image == np.array(colour, dtype=np.uint8)).all(axis=-1)


# --- overlay -------------------------------------------------------------------------


def test_overlay_shape_dtype_and_frame_block(frames, pil):
    frame = frames[-1]
    image = overlay(frame, [0.3, 0.5, 0.0])
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.shape[0] % 16 == 0 and image.shape[1] % 16 == 0
    assert image.shape[0] > 96 * SCALE  # room for the panel
    # The frame really is in the image, upscaled by nearest neighbour at the top left.
    expected = np.repeat(np.repeat(frame, SCALE, axis=0), SCALE, axis=1)
    np.testing.assert_array_equal(image[: 96 * SCALE, : 96 * SCALE], expected)


@pytest.mark.parametrize("scale", [1, 2, 3])
def test_overlay_size_is_a_multiple_of_16_for_any_scale(frames, pil, scale):
    image = overlay(frames[0], [0.0, 0.0, 0.0], scale=scale)
    assert image.shape[0] % 16 == 0 and image.shape[1] % 16 == 0
    np.testing.assert_array_equal(image[: 96 * scale : scale, : 96 * scale : scale], frames[0])


def test_overlay_size_does_not_depend_on_actions_or_expert(frames, pil):
    actions = [[-1, 0, 0], [1, 1, 1], [0, 0.5, 0.2], [5.0, -3.0, 9.0], [float("nan"), 0, 0]]
    shapes = {overlay(f, a).shape for f, a in zip(frames, actions, strict=False)}
    shapes |= {overlay(f, a, expert_action=[0.1, 0.2, 0.3]).shape for f, a in zip(frames, actions, strict=False)}
    assert len(shapes) == 1


def test_steer_bar_grows_left_or_right(frames, pil):
    left = _mask(overlay(frames[0], [-1.0, 0.0, 0.0]), POLICY_COLOUR)
    right = _mask(overlay(frames[0], [1.0, 0.0, 0.0]), POLICY_COLOUR)
    only_left, only_right = left & ~right, right & ~left
    assert only_left.any() and only_right.any()
    assert not only_left[: 96 * SCALE].any()  # the bars are in the panel, not on the frame
    cols_left, cols_right = np.nonzero(only_left)[1], np.nonzero(only_right)[1]
    assert cols_left.max() < cols_right.min()  # the -1 bar lies wholly left of the +1 bar


def test_gas_and_brake_bars_grow_with_the_value(frames, pil):
    idle = _mask(overlay(frames[0], [0.0, 0.0, 0.0]), POLICY_COLOUR).sum()
    gas = _mask(overlay(frames[0], [0.0, 1.0, 0.0]), POLICY_COLOUR).sum()
    half_gas = _mask(overlay(frames[0], [0.0, 0.5, 0.0]), POLICY_COLOUR).sum()
    brake = _mask(overlay(frames[0], [0.0, 0.0, 1.0]), POLICY_COLOUR).sum()
    assert idle < half_gas < gas
    assert brake > idle


def test_expert_row_is_drawn_only_when_given(frames, pil):
    action = [0.2, 0.6, 0.0]
    alone = overlay(frames[0], action)
    compared = overlay(frames[0], action, expert_action=[-0.4, 0.3, 0.1])
    assert alone.shape == compared.shape
    assert not _mask(alone, EXPERT_COLOUR).any()
    assert _mask(compared, EXPERT_COLOUR).any()
    assert not np.array_equal(alone, compared)
    # The policy's bars are unchanged by the expert's presence.
    np.testing.assert_array_equal(_mask(alone, POLICY_COLOUR), _mask(compared, POLICY_COLOUR))


def test_overlay_accepts_arrays_and_tensors(frames, pil):
    torch = pytest.importorskip("torch")
    from_list = overlay(frames[0], [0.5, 0.25, 0.0], expert_action=[0.0, 1.0, 0.0])
    from_numpy = overlay(
        frames[0], np.array([0.5, 0.25, 0.0], dtype=np.float32), expert_action=np.array([0.0, 1.0, 0.0])
    )
    from_torch = overlay(
        frames[0], torch.tensor([0.5, 0.25, 0.0], requires_grad=True), expert_action=torch.tensor([[0.0, 1.0, 0.0]])
    )
    np.testing.assert_array_equal(from_list, from_numpy)
    np.testing.assert_array_equal(from_list, from_torch)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((96, 96, 3), dtype=np.float32),
        np.zeros((96, 96), dtype=np.uint8),
        np.zeros((96, 96, 4), dtype=np.uint8),
    ],
    ids=["float", "gray", "rgba"],
)
def test_overlay_rejects_bad_frames(bad):
    with pytest.raises(ValueError, match=r"shape \(96, 96(, [34])?\) dtype (float32|uint8)"):
        overlay(bad, [0.0, 0.0, 0.0])


def test_overlay_rejects_bad_actions(frames):
    with pytest.raises(ValueError, match="3 numbers"):
        overlay(frames[0], [0.0, 1.0])
    with pytest.raises(ValueError, match="expert_action"):
        overlay(frames[0], [0.0, 1.0, 0.0], expert_action=[1, 2, 3, 4])


# --- write_video ---------------------------------------------------------------------


def test_write_mp4_reads_back(frames, tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    target = tmp_path / "nested" / "dir" / "episode.mp4"
    assert write_video(target, frames, fps=25) == target
    assert target.stat().st_size > 0
    assert [p.name for p in target.parent.iterdir()] == ["episode.mp4"]  # no temporary file left
    with imageio.get_reader(target) as reader:
        shapes = [np.asarray(image).shape for image in reader]
    assert shapes == [frames[0].shape] * N_FRAMES


def test_write_gif_reads_back(frames, tmp_path):
    iio = pytest.importorskip("imageio.v3")
    pytest.importorskip("PIL")
    target = tmp_path / "episode.gif"
    assert write_video(str(target), frames, fps=10) == target
    assert target.stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == ["episode.gif"]
    images = iio.imread(target, index=None)
    assert images.shape[0] == N_FRAMES and images.shape[1:3] == frames[0].shape[:2]


def test_write_overlay_images(frames, tmp_path, pil):
    pytest.importorskip("imageio_ffmpeg")
    imageio = pytest.importorskip("imageio.v2")
    images = [overlay(f, [np.sin(i), i / N_FRAMES, 0.0], expert_action=[0.0, 0.5, 0.0]) for i, f in enumerate(frames)]
    target = write_video(tmp_path / "overlay.mp4", images)
    with imageio.get_reader(target) as reader:
        assert [np.asarray(image).shape for image in reader] == [images[0].shape] * N_FRAMES


def test_unknown_suffix_raises_and_writes_nothing(frames, tmp_path):
    target = tmp_path / "episode.avi"
    with pytest.raises(ValueError, match=r"episode\.avi.*\.mp4.*\.gif"):
        write_video(target, frames)
    assert list(tmp_path.iterdir()) == []


def test_no_images_raises(tmp_path):
    with pytest.raises(ValueError, match="no images"):
        write_video(tmp_path / "episode.mp4", [])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_failure_mid_write_leaves_nothing(frames, tmp_path, suffix):
    pytest.importorskip("imageio")
    pytest.importorskip("imageio_ffmpeg" if suffix == ".mp4" else "PIL")
    target = tmp_path / f"episode{suffix}"
    broken = [*frames[:5], np.zeros((64, 64, 3), dtype=np.uint8), *frames[5:]]
    with pytest.raises(ValueError, match=r"image 5 has shape \(64, 64, 3\)"):
        write_video(target, broken)
    assert list(tmp_path.iterdir()) == []  # neither the video nor its temporary file
    target.write_bytes(b"previous video")  # an existing file survives a failed rewrite
    with pytest.raises(ValueError, match="image 5"):
        write_video(target, broken)
    assert [p.name for p in tmp_path.iterdir()] == [target.name]
    assert target.read_bytes() == b"previous video"
