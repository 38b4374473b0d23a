"""Writers of the benchmarks' on-disk layouts (tiny files in each reference's exact layout),
shared by the reader tests and the paper-suite tests; ``write_paper_data(root)`` lays out
every benchmark of ``d4rt eval --suite paper`` under ``root/<benchmark>/``."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from d4rt.eval.datasets import bonn, kitti_depth, scannet
from d4rt.eval.datasets.sintel import write_cam, write_dpt
from d4rt.io.formats import write_depth_png

H, W = 4, 6


def frame(i: int, h: int = H, w: int = W) -> np.ndarray:
    """A flat frame whose colour encodes its index i (< 256)."""
    return np.full((h, w, 3), i, dtype=np.uint8)


def save_image(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(path, quality=100) if path.suffix == ".jpg" else Image.fromarray(rgb).save(path)


def save_depth(path: Path, metres, scale: float, h: int = H, w: int = W) -> None:
    """A depth png: ``metres`` a map, or a constant with one invalid (0) pixel at the top left."""
    path.parent.mkdir(parents=True, exist_ok=True)
    depth = np.array(metres, dtype=np.float64)
    if depth.ndim == 0:
        depth = np.full((h, w), float(depth))
        depth[0, 0] = 0.0
    write_depth_png(path, depth, scale)


def rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def rot_y(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1.0, 0], [-np.sin(a), 0, np.cos(a)]])


def write_bonn_raw(root: Path, seq: str, n: int) -> None:
    base = root / f"rgbd_bonn_{seq}"
    rows = []
    for i in range(n):
        stamp = f"{1548266470.0 + i / 30:.6f}"
        save_image(base / "rgb" / f"{stamp}.png", frame(i))
        save_depth(base / "depth" / f"{stamp}.png", 1.0 + i / 100, bonn.DEPTH_SCALE)
        # frame i: camera at (i, 0, 0), rotated 90 deg about z (quaternion x y z w)
        rows.append([float(stamp), i, 0, 0, 0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    (base / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n"
                                          + "\n".join(" ".join(map(str, r)) for r in rows))


def write_re10k(root: Path, seq: str, n_rows: int, on_disk: list[int], world_to_cam: np.ndarray | None = None,
                size: tuple[int, int] = (H, W), seed: int = 0) -> np.ndarray:
    """Camera file of n_rows frames (world -> camera = ``world_to_cam`` (n_rows, 4, 4),
    default translation (i, 0, 0)), images for rows ``on_disk`` (flat, or random with
    ``size`` > the default); returns the timestamps."""
    stamps = 1000 * np.arange(n_rows) + 33366
    lines = ["https://www.youtube.com/watch?v=abc"]
    rng = np.random.default_rng(seed)
    for i, s in enumerate(stamps):
        w2c = np.hstack([np.eye(3), [[i], [0], [0]]]) if world_to_cam is None else world_to_cam[i, :3]
        lines.append(" ".join(map(repr, [int(s), 0.5, 0.9, 0.5, 0.5, 0, 0, *w2c.reshape(-1).tolist()])))
    (root / "test").mkdir(parents=True, exist_ok=True)
    (root / "test" / f"{seq}.txt").write_text("\n".join(lines) + "\n")
    for i in on_disk:
        image = frame(i) if size == (H, W) else rng.integers(0, 256, (*size, 3), dtype=np.uint8)
        save_image(root / "test" / seq / f"{stamps[i]}.png", image)
    return stamps


def write_kitti_odometry(root: Path, seq: str, poses: np.ndarray, k: np.ndarray, t2: np.ndarray,
                         size: tuple[int, int] = (H, W), seed: int = 0) -> dict[str, np.ndarray]:
    """``sequences/<seq>/image_2`` (flat frames for the default size, else random),
    ``calib.txt`` with P2 = K [I | t2], ``poses/<seq>.txt`` of camera-0 -> world
    ``poses`` (T, 3, 4); returns the projection matrices."""
    base = root / "sequences" / seq
    rng = np.random.default_rng(seed)
    for i in range(len(poses)):
        image = frame(i) if size == (H, W) else rng.integers(0, 256, (*size, 3), dtype=np.uint8)
        save_image(base / "image_2" / f"{i:06d}.png", image)
    p = {f"P{j}": np.hstack([k, np.zeros((3, 1))]) for j in range(4)}
    p["P2"] = np.hstack([k, (k @ t2)[:, None]])
    (base / "calib.txt").write_text("".join(f"{n}: {' '.join(map(repr, m.reshape(-1).tolist()))}\n"
                                            for n, m in p.items()) + "Tr: " + " ".join(["0"] * 12) + "\n")
    (root / "poses").mkdir(parents=True, exist_ok=True)
    np.savetxt(root / "poses" / f"{seq}.txt", poses.reshape(len(poses), 12), fmt="%.17g")
    return p


# ------------------------------------------------------------------ the paper suite's data
SUITE_SIZE = (16, 24)
"""(H, W) of the suite's generated frames."""


def trajectory(t: int, seed: int) -> np.ndarray:
    """(t, 4, 4) camera -> world: a curved path turning about y and z (never on a line)."""
    rng = np.random.default_rng(seed)
    c2w = np.tile(np.eye(4), (t, 1, 1))
    for i in range(t):
        c2w[i, :3, :3] = rot_y(3 * i) @ rot_z(2 * i + rng.uniform(-0.5, 0.5))
        c2w[i, :3, 3] = [0.1 * i, 0.03 * i * i, 0.02 * i + 0.01 * np.sin(i)]
    return c2w


def intrinsics(h: int, w: int) -> np.ndarray:
    return np.array([[1.1 * w, 0, w / 2], [0, 1.1 * w, h / 2], [0, 0, 1.0]])


def _video(t: int, h: int, w: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (t, h, w, 3), dtype=np.uint8)


def _depth(t: int, h: int, w: int, seed: int, scale: float | None = None) -> np.ndarray:
    """(t, h, w) depth in [1, 5] m with one invalid pixel per frame (a png's steps when
    ``scale``)."""
    d = np.random.default_rng(seed).uniform(1.0, 5.0, (t, h, w))
    d[:, 0, 0] = 0.0
    return d if scale is None else np.round(d * scale) / scale


def write_sintel(root: Path, seq: str = "alley_2", t: int = 4, seed: int = 1) -> None:
    h, w = SUITE_SIZE
    write_sintel_frames(root, seq, _video(t, h, w, seed), _depth(t, h, w, seed), np.tile(intrinsics(h, w), (t, 1, 1)),
                        np.linalg.inv(trajectory(t, seed)))


def write_sintel_frames(root: Path, seq: str, video: np.ndarray, depth: np.ndarray, k: np.ndarray,
                        world_to_cam: np.ndarray) -> None:
    """Sequence ``seq`` of frames (T,H,W,3) uint8, depth (T,H,W) m, K (T,3,3) px and
    world_to_cam (T,4,4) in Sintel's layout under ``root``."""
    for i in range(len(video)):
        name = f"frame_{i + 1:04d}"
        save_image(root / "training" / "final" / seq / f"{name}.png", video[i])
        (root / "training" / "depth" / seq).mkdir(parents=True, exist_ok=True)
        (root / "training" / "camdata_left" / seq).mkdir(parents=True, exist_ok=True)
        write_dpt(root / "training" / "depth" / seq / f"{name}.dpt", depth[i])
        write_cam(root / "training" / "camdata_left" / seq / f"{name}.cam", k[i], world_to_cam[i])


def write_scannet(root: Path, scene: str = "scene0707_00", t: int = 4, seed: int = 2) -> None:
    """The prepared layout (color_90, depth_90, pose_90.txt, intrinsic_depth.txt)."""
    h, w = SUITE_SIZE
    video, depth = _video(t, h, w, seed), _depth(t, h, w, seed, scannet.DEPTH_SCALE)
    base = root / scene
    for i in range(t):
        save_image(base / "color_90" / f"frame_{i:04d}.jpg", video[i])
        save_depth(base / "depth_90" / f"frame_{i:04d}.png", depth[i], scannet.DEPTH_SCALE)
    np.savetxt(base / "pose_90.txt", trajectory(t, seed).reshape(t, 16), fmt="%.17g")
    k = np.eye(4)
    k[:3, :3] = intrinsics(h, w)
    (base / "intrinsic").mkdir()
    np.savetxt(base / "intrinsic" / "intrinsic_depth.txt", k, fmt="%.17g")


def write_kitti_depth(root: Path, drive: str = "2011_09_26_drive_0002_sync", t: int = 4, seed: int = 3) -> None:
    """The gathered layout (image_gathered, groundtruth_depth_gathered)."""
    h, w = SUITE_SIZE
    video, depth = _video(t, h, w, seed), _depth(t, h, w, seed, kitti_depth.DEPTH_SCALE)
    base = root / kitti_depth.GATHERED
    for i in range(t):
        name = f"{i + 5:010d}.png"
        save_image(base / "image_gathered" / f"{drive}_02" / name, video[i])
        save_depth(base / "groundtruth_depth_gathered" / f"{drive}_02" / name, depth[i], kitti_depth.DEPTH_SCALE)


def write_bonn(root: Path, seq: str = "balloon2", t: int = 4, seed: int = 4) -> None:
    """The prepared layout (rgb_110, depth_110, groundtruth_110.txt)."""
    from d4rt.transforms import matrix_to_quaternion

    h, w = SUITE_SIZE
    video, depth, c2w = _video(t, h, w, seed), _depth(t, h, w, seed, bonn.DEPTH_SCALE), trajectory(t, seed)
    base = root / f"rgbd_bonn_{seq}"
    for i in range(t):
        save_image(base / "rgb_110" / f"{i:04d}.png", video[i])
        save_depth(base / "depth_110" / f"{i:04d}.png", depth[i], bonn.DEPTH_SCALE)
    q = np.stack([matrix_to_quaternion(r) for r in c2w[:, :3, :3]])  # (w, x, y, z)
    rows = np.column_stack([np.arange(t), c2w[:, :3, 3], q[:, 1:], q[:, :1]])
    np.savetxt(base / "groundtruth_110.txt", rows, fmt="%.17g")


def write_tapvid3d(path: Path, t: int = 4, n: int = 12, seed: int = 5, world: bool = False) -> None:
    """One TAPVid-3D .npz (tracks in camera metres, fx_fy_cx_cy; ``world``: with
    extrinsics_w2c, St4RTrack's release)."""
    h, w = SUITE_SIZE
    rng = np.random.default_rng(seed)
    k = intrinsics(h, w)
    xyz = rng.normal(size=(1, n, 3)) * [0.5, 0.4, 0.5] + [0, 0, 4.0] + np.linspace(0, 0.3, t)[:, None, None]
    vis = rng.random((t, n)) > 0.25
    first = rng.integers(0, t, n)
    vis[first, np.arange(n)] = True
    vis[0, : n // 2] = True
    uv = xyz[first, np.arange(n), :2] / xyz[first, np.arange(n), 2:] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
    jpeg = []
    for image in _video(t, h, w, seed):
        buf = io.BytesIO()
        Image.fromarray(image).save(buf, format="JPEG", quality=95)
        jpeg.append(buf.getvalue())
    fields = dict(images_jpeg_bytes=np.array(jpeg), tracks_XYZ=xyz.astype(np.float32), visibility=vis,
                  queries_xyt=np.column_stack([np.clip(uv, 0, [w - 1, h - 1]), first]).astype(np.float32),
                  fx_fy_cx_cy=np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]]))
    if world:
        fields["extrinsics_w2c"] = np.linalg.inv(trajectory(t, seed))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **fields)


def write_paper_data(root: Path, kitti_frames: int = 20) -> None:
    """Every benchmark of ``d4rt eval --suite paper`` under ``root/<benchmark>/``, a few
    frames of 16x24 each; KITTI odometry with ``kitti_frames`` frames (more than one model
    clip: the chunked pipeline)."""
    root = Path(root)
    for i, source in enumerate(("drivetrack", "adt", "pstudio")):
        write_tapvid3d(root / "tapvid3d" / source / f"{source}_0.npz", seed=10 + i, world=source != "pstudio")
    write_sintel(root / "sintel")  # depth and pose
    write_sintel(root / "sintel", "alley_1", seed=11)  # depth only: not one of the 14 pose sequences
    write_scannet(root / "scannet")
    write_kitti_depth(root / "kitti_depth")
    write_bonn(root / "bonn")
    h, w = SUITE_SIZE
    write_re10k(root / "realestate10k", "000c3ab189999a83", 5, list(range(5)),
                world_to_cam=np.linalg.inv(trajectory(5, 6)), size=SUITE_SIZE, seed=6)
    c2w = trajectory(kitti_frames, 7)
    write_kitti_odometry(root / "kitti_odometry", "00", c2w[:, :3], intrinsics(h, w), np.array([0.06, 0, 0.002]),
                         size=SUITE_SIZE, seed=7)


def write_pointodyssey(root: Path, t: int = 4, n: int = 10, seed: int = 8) -> str:
    """One PointOdyssey sequence (a training dataset of ``d4rt.data.datasets``) with depth,
    cameras and tracks that project where ``trajs_2d`` says; returns its id."""
    h, w = SUITE_SIZE
    rng = np.random.default_rng(seed)
    seq = root / "val" / "walk"
    c2w, k = trajectory(t, seed), intrinsics(h, w)
    depth = np.round(_depth(t, h, w, seed) * 65.535) / 65.535  # png steps of 1000/65535 m
    for i, image in enumerate(_video(t, h, w, seed)):
        save_image(seq / "rgbs" / f"rgb_{i:05d}.jpg", image)
        save_depth(seq / "depths" / f"depth_{i:05d}.png", depth[i], 65.535)
    cam = rng.normal(size=(t, n, 3)) * [0.5, 0.4, 0.5] + [0, 0, 4.0]
    world = np.einsum("tij,tnj->tni", c2w[:, :3, :3], cam) + c2w[:, None, :3, 3]
    uv = cam[..., :2] / cam[..., 2:] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
    np.savez(seq / "anno.npz", trajs_2d=uv, trajs_3d=world, visibs=rng.random((t, n)) > 0.3,
             intrinsics=np.broadcast_to(k, (t, 3, 3)), extrinsics=np.linalg.inv(c2w))
    return "val/walk"
