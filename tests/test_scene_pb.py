"""tools.scene_pb's hand-laid SceneUpdate bytes decode, with Foxglove's own schema, to the same
message foxglove-sdk builds from its classes."""
from __future__ import annotations

import numpy as np
import pytest

from tools.scene_pb import line_list, scene_update

fm = pytest.importorskip("foxglove.messages", reason="foxglove-sdk is not installed")
descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2", reason="protobuf (test extra) is not installed")
from google.protobuf import descriptor_pool, message_factory  # noqa: E402


def scene_update_class():
    pool = descriptor_pool.DescriptorPool()
    fds = descriptor_pb2.FileDescriptorSet.FromString(fm.SceneUpdate.get_schema().data)
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))


@pytest.mark.parametrize("indices", [None, [0, 1, 1, 2, 2, 0], []])
def test_line_list_decodes_as_foxglove_builds_it(indices):
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(3, 2))
    pts[1, 0] = 0.0                                   # a zero the library would leave out
    t_ns = 12_345_678_901
    ours = scene_update(t_ns, "world", "rab", [line_list(pts, indices, (0.2, 0.55, 1.0, 0.5), 0.01, 0.02)])
    theirs = fm.SceneUpdate(entities=[fm.SceneEntity(
        timestamp=fm.Timestamp(sec=12, nsec=345_678_901), frame_id="world", id="rab",
        lines=[fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineList, thickness=0.01,
            pose=fm.Pose(position=fm.Vector3(x=0.0, y=0.0, z=0.02), orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
            points=[fm.Point3(x=x, y=y, z=0.0) for x, y in pts.tolist()], indices=list(indices or []),
            color=fm.Color(r=0.2, g=0.55, b=1.0, a=0.5))])]).encode()
    cls = scene_update_class()
    assert cls.FromString(ours) == cls.FromString(theirs)


def test_an_empty_update_and_whole_seconds():
    cls = scene_update_class()
    ours = scene_update(3_000_000_000, "world", "radio", [])
    theirs = fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=fm.Timestamp(sec=3, nsec=0), frame_id="world",
                                                     id="radio")]).encode()
    assert cls.FromString(ours) == cls.FromString(theirs)
