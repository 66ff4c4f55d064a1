"""hgloc.training.precision: bf16 autocast keeps the pose and the loss in fp32."""

from __future__ import annotations

import torch

from tests import helpers

SMALL = helpers.SMALL


def test_bf16_autocast_keeps_pose_and_loss_fp32():
    from hgloc.losses import PoseLoss
    from hgloc.models import build_model

    model = build_model("hourglasssum-pose", weights=None, input_size=(32, 32), **SMALL).train()
    x = torch.randn(4, 3, 32, 32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q, t = model(x)
        body = model.encoder(x)[-1]
        loss, parts = PoseLoss(beta=3.0)(
            q, t, torch.tensor([[1.0, 0, 0, 0]]).expand(4, 4), torch.zeros(4, 3)
        )
    assert body.dtype == torch.bfloat16  # autocast is really on for the body
    assert q.dtype == t.dtype == torch.float32
    assert loss.dtype == parts["loss_t"].dtype == parts["loss_q"].dtype == torch.float32
    model.eval()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q, t = model(x)
    assert q.dtype == torch.float32 and torch.allclose(q.norm(dim=-1), torch.ones(4))
