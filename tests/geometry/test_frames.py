"""Frame graphs from posed images: z-buffer visibility, camera frame, GT matches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sga.data import DataError
from sga.geometry import graph_from_labelled_points, instance_names, load_scan
from sga.geometry.frames import (
    CameraFrame,
    frame_graph,
    load_posed_frames,
    project,
    visible_mask,
)

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "scannet"
K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _grid(x0: float, x1: float, y0: float, y1: float, z: float, step: float = 0.02):
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.c_[xs.ravel(), ys.ravel(), np.full(xs.size, z)]


def test_zbuffer_hides_occluded_points_and_graph_is_in_camera_frame() -> None:
    front = _grid(-0.3, 0.3, -0.3, 0.3, 2.0)  # a square in front
    back = _grid(-1.5, 1.5, -1.0, 1.0, 4.0)  # a wall behind it
    box = _grid(3.0, 3.5, 0.0, 0.5, 3.0)  # outside the image (x/z>0.64)
    xyz = np.r_[front, back, box]
    ins = np.r_[np.full(len(front), 1), np.full(len(back), 2), np.full(len(box), 3)]
    # camera 1 m above world origin looking along +z: cam_to_world = translation
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, -1.0]
    f = CameraFrame("0", "s", K, T, image_size=(640, 480))
    vis = visible_mask(xyz, f, cell=8)
    assert vis[: len(front)].all()
    vis_back = vis[len(front) : len(front) + len(back)]
    hidden = (np.abs(back[:, 0]) < 0.4) & (np.abs(back[:, 1]) < 0.4)  # shadow: 0.5
    assert not vis_back[hidden].any()  # the square occludes these
    assert vis_back[~hidden].mean() > 0.5
    assert not vis[len(front) + len(back) :].any()
    names = {1: "picture", 2: "wall", 3: "box"}
    scan = graph_from_labelled_points(xyz, ins, names, text=False)
    g, m, clouds = frame_graph(xyz, ins, names, f, scan, text=False)
    assert g.ids == ["1", "2"] and m.tolist() == [0, 1]
    np.testing.assert_allclose(g.pos[0].numpy(), [0, 0, 3.0], atol=0.02)  # cam frame
    np.testing.assert_allclose(
        g.transform(T).pos[0].numpy(), scan.pos[0].numpy(), atol=0.02
    )
    assert clouds[2].shape[1] == 3 and g.meta["frame_id"] == "0"
    # a camera looking away sees nothing: an empty graph, not an error
    away = np.eye(4)
    away[:3, :3] = np.diag([1.0, -1.0, -1.0])
    away[:3, 3] = [0, 0, -1.0]
    ge, me, _ = frame_graph(
        xyz, ins, names, CameraFrame("1", "s", K, away), scan, text=False
    )
    assert len(ge) == 0 and ge.meta["empty"] and me.shape == (0,)


def test_bad_poses_raise() -> None:
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(DataError, match="finite"):
        CameraFrame("0", "s", K, bad)
    with pytest.raises(DataError, match="rotation"):
        CameraFrame("0", "s", K, np.diag([2.0, 1, 1, 1]))
    with pytest.raises(DataError, match="intrinsics"):
        CameraFrame("0", "s", np.zeros((3, 3)), np.eye(4))


def test_real_posed_frames_match_scan_graph() -> None:
    infos = DATA / "posed_images" / "scannet_infos.pkl"
    if not infos.is_file() or not (DATA / "scans" / "scene0000_00").is_dir():
        pytest.skip("shared ScanNet posed images / scan not available")
    scan = load_scan(DATA / "scans" / "scene0000_00")
    names = instance_names(scan.instance_ids, scan.sem_labels)
    sg = graph_from_labelled_points(scan.xyz, scan.instance_ids, names, text=False)
    frames, skipped = load_posed_frames(infos, "scene0000_00")
    assert [f.frame_id for f in frames] == ["00000", "00011", "00102"] and not skipped
    image = pytest.importorskip("PIL.Image")
    for f in frames:
        g, m, _ = frame_graph(scan.xyz, scan.instance_ids, names, f, sg, text=False)
        assert len(g) >= 5 and (m >= 0).all()
        assert [sg.ids[j] for j in m] == g.ids
        assert all(sg.names[j] == n for j, n in zip(m, g.names, strict=True))
        # every node is in front of the camera
        assert (g.pos[:, 2] > 0).all()
        # the pose is right: vertex colours agree with the photo at their pixels
        img = np.asarray(
            image.open(DATA / "posed_images" / "scene0000_00" / f"{f.frame_id}.jpg"),
            dtype=np.float64,
        )
        vis = visible_mask(scan.xyz, f)
        _, uv = project(scan.xyz[vis], f)
        px = img[uv[:, 1].astype(int), uv[:, 0].astype(int)].mean(1)
        assert np.corrcoef(px, scan.rgb[vis].mean(1))[0, 1] > 0.5


def test_load_posed_frames_skips_non_finite_poses(tmp_path: Path) -> None:
    import pickle

    bad = np.eye(4)
    bad[1, 1] = np.inf
    info = {
        "point_cloud": {"lidar_idx": "scene0001_00"},
        "intrinsics": np.eye(4) * 500,
        "extrinsics": [np.eye(4), bad],
        "img_paths": ["a/00000.jpg", "a/00005.jpg"],
        "annos": {"axis_align_matrix": np.eye(4)},
    }
    info["intrinsics"][2, 2] = info["intrinsics"][3, 3] = 1.0
    p = tmp_path / "infos.pkl"
    p.write_bytes(pickle.dumps([info]))
    frames, skipped = load_posed_frames(p)
    assert [f.frame_id for f in frames] == ["00000"]
    assert skipped[0]["frame_id"] == "00005" and "finite" in skipped[0]["reason"]
    p.write_bytes(pickle.dumps([{"point_cloud": {"lidar_idx": "x"}}]))
    with pytest.raises(DataError, match="missing field"):
        load_posed_frames(p)
