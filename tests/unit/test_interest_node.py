"""The robot process's per-frame step (deploy/interest.py InterestNode) without a bus: smoothing and
flagging, fleet maps written or rejected with their reason, and the rerun recording of the top k."""

from __future__ import annotations

import numpy as np
import torch

from lookout import codec
from lookout.deploy.interest import InterestNode
from lookout.interest import ConvAutoencoder, InterestModel, InterestOptions
from lookout.messages import UninterestingMap


def test_node_scores_smooths_flags_and_takes_fleet_maps(tmp_path):
    import rerun as rr

    torch.manual_seed(0)
    model = InterestModel(ConvAutoencoder(channels=8, width=8), InterestOptions(memory_size=10, online_write=False))
    rec = rr.RecordingStream("test-interest", recording_id="t")
    rec.save(str(tmp_path / "i.rrd"))
    node = InterestNode(
        model, "r1", threshold=0.1, smoothing=0.5, fleet_writes=3, max_map_bytes=1 << 16, top_k=2, recording=rec
    )
    frame = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)  # resized to 96 x 96
    s0, code = node.frame(frame, 0, 1.0)
    s1, _ = node.frame(frame, 1, 1.1)
    assert s0.flagged and s1.level == s0.level and s1.smoothed == s0.level
    assert not node.fleet_message(b"junk") and node.last_rejection == "malformed:magic"
    wrong = UninterestingMap(stamp=1.0, sender="op", code=np.zeros((8, 6, 6), np.float32))
    assert not node.fleet_message(codec.encode(wrong)) and node.last_rejection == "malformed:shape"
    own = UninterestingMap(stamp=1.0, sender="r1", code=code.numpy())
    assert node.fleet_message(codec.encode(own)) and node.fleet_maps == 0  # its own map is already known
    op = UninterestingMap(stamp=1.0, sender="op", code=code.numpy())
    assert node.fleet_message(codec.encode(op)) and node.fleet_maps == 1
    s2, _ = node.frame(frame, 2, 1.2)
    assert s2.level < s0.level and s2.fleet_rejected == 2 and s2.fleet_maps == 1
    assert s2.smoothed == 0.5 * s2.level + 0.5 * s1.smoothed
    codec.decode(codec.encode(s2), type(s2), max_bytes=4096)  # within its codec bounds
    rec.flush()
    assert (tmp_path / "i.rrd").stat().st_size > 0
