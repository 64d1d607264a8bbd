"""The log writer's fast paths give the bytes of the slow ones (issue 19): the /scene
message packed in one struct for the usual pose, and the generic encoding wherever a
moving point or the reference lies on an axis, both equal to the Foxglove SDK's own
encoding of the same scene."""

from __future__ import annotations

import random

from cosim.scene import FiveBarScene, Geometry

GEOMETRY = Geometry(l11=0.2, l12=0.25, l21=0.2, l22=0.25, base_distance=0.12,
                    center_x=0.0, center_y=0.25, radius=0.05)


def scenes(sdk: bool, poses: list, monkeypatch) -> list[bytes]:
    monkeypatch.setattr(FiveBarScene, "sdk", sdk)
    scene = FiveBarScene(GEOMETRY, trace_points=30, encoding="protobuf")
    return [scene.update(*pose) for pose in poses]


def test_the_packed_scene_is_the_sdks_scene_in_every_pose(monkeypatch) -> None:
    rnd = random.Random(19)
    poses = []
    for i in range(400):
        # theta11 or theta21 = 0 puts an elbow on the x axis (y = 0): the generic path
        angles = [rnd.choice([0.0, rnd.uniform(0.3, 2.8)]), rnd.choice([0.0, 1.2]),
                  rnd.uniform(-3.0, 3.0), rnd.uniform(0.5, 2.5)]
        ref = rnd.choice([None, (0.0, 0.2), (0.1, 0.0), (float("nan"), 0.2),
                          (rnd.uniform(-0.1, 0.1), rnd.uniform(0.1, 0.3))])
        poses.append((i * 40_000_000 + rnd.randrange(3), *angles, ref))
    fast = scenes(False, poses, monkeypatch)
    assert fast == scenes(True, poses, monkeypatch)
    # both paths were taken: poses with every moving point off the axes, and others
    usual = [p for p in poses if p[1] != 0.0 and p[2] != 0.0]
    assert 50 < len(usual) < len(poses) - 50
    assert all(fast)
