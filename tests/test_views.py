"""hgloc.views against an analytic ray-cast scene: warps, labels of warped views, registration.

The scene (a slanted plane behind a box, with a smooth texture that differs on the box) is
ray-cast exactly in float64 from any camera, so a warped view can be compared with the true
rendering from the moved camera and a registered depth with the true depth.
"""

from __future__ import annotations

import ast
import math
import sys
from pathlib import Path

import pytest
import torch

import hgloc.views as views
from hgloc.geometry import matrix_to_pose, pose_to_matrix
from hgloc.views import (
    fill_depth_holes,
    moved_label,
    moved_pose,
    perturbation,
    random_perturbation,
    register_depth,
    warp_view,
)

H, W = 24, 32
#: Plane n . X = d (world frame); z = 2 + 0.3 x + 0.1 y in front of the first camera.
PLANE_N, PLANE_D = (-0.3, -0.1, 1.0), 2.0
#: Axis-aligned box (world frame), min and max corners.
BOX = ((-0.3, -0.25, 1.2), (0.2, 0.15, 1.5))


def intrinsics(f: float, h: int = H, w: int = W) -> torch.Tensor:
    """Kinect-like intrinsics scaled from 640x480 to ``w x h``, principal point centred."""
    s = w / 640
    return torch.tensor(
        [[f * s, 0, (w - 1) / 2], [0, f * s, (h - 1) / 2], [0, 0, 1]], dtype=torch.float64
    )


def pixel_grid(h: int = H, w: int = W) -> torch.Tensor:
    v, u = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return torch.stack([u, v], dim=-1).reshape(-1, 2).double()


def raycast(world_from_cam, K, uv, box: bool = True):
    """Return ``(z, X)`` of the rays through pixels ``uv`` ``(N, 2)``: camera z and world point."""
    ray = torch.cat([(uv - K[:2, 2]) / K.diagonal()[:2], torch.ones(len(uv), 1).double()], 1)
    d, o = ray @ world_from_cam[:3, :3].T, world_from_cam[:3, 3]  # world, z_cam(d) = 1
    n = torch.tensor(PLANE_N, dtype=torch.float64)
    t = (PLANE_D - n @ o) / (d @ n)
    t = torch.where(t > 0, t, math.inf)
    if box:
        lo, hi = (torch.tensor(c, dtype=torch.float64) for c in BOX)
        t1, t2 = (lo - o) / d, (hi - o) / d
        near = torch.minimum(t1, t2).amax(-1)
        far = torch.maximum(t1, t2).amin(-1)
        hit = (near <= far) & (near > 0)
        t = torch.where(hit & (near < t), near, t)
    return t, o + t[:, None] * d


def texture(X: torch.Tensor) -> torch.Tensor:
    """Smooth colour ``(N, 3)`` of world points; the box is blue, the plane is not."""
    lo, hi = (torch.tensor(c, dtype=torch.float64) for c in BOX)
    on_box = ((X >= lo - 1e-6) & (X <= hi + 1e-6)).all(-1)
    r = 0.5 + 0.4 * torch.sin(2 * math.pi * X[:, 0] / 1.5)
    g = 0.5 + 0.4 * torch.cos(2 * math.pi * (X[:, 1] + 0.5 * X[:, 2]) / 1.5)
    return torch.stack([r, g, on_box.double()], -1)


def render(world_from_cam, K, h: int = H, w: int = W, box: bool = True):
    """Return ``(image (3, h, w), depth (1, h, w))`` float64 of the scene."""
    z, X = raycast(world_from_cam, K, pixel_grid(h, w), box)
    image = texture(X).T.reshape(3, h, w)
    return image, torch.where(torch.isfinite(z), z, 0).reshape(1, h, w)


def rigid(axis_angle, shift) -> torch.Tensor:
    """``[R(axis_angle) | shift]`` as a float64 ``(4, 4)``."""
    q = torch.cat([torch.tensor([1.0]), torch.zeros(3)]).double()
    T = pose_to_matrix(q, torch.tensor(shift, dtype=torch.float64))
    v = torch.tensor(axis_angle, dtype=torch.float64)
    angle = torch.linalg.vector_norm(v)
    if angle > 0:
        k = v / angle
        Kx = torch.tensor([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]]).double()
        T[:3, :3] = torch.eye(3).double() + angle.sin() * Kx + (1 - angle.cos()) * Kx @ Kx
    return T


def batch(*xs, device):
    return [x[None].float().to(device) for x in xs]


def test_identity_warp_returns_input(device):
    g = torch.Generator().manual_seed(0)
    image = torch.rand(2, 3, H, W, generator=g)
    depth = 1 + 2 * torch.rand(2, 1, H, W, generator=g)
    depth[torch.rand(2, 1, H, W, generator=g) < 0.1] = 0  # holes: no measurement
    K = intrinsics(525.0).float().expand(2, 3, 3)
    fill = torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    out, valid = warp_view(
        image.to(device),
        depth.to(device),
        K.to(device),
        torch.eye(4).expand(2, 4, 4).to(device),
        fill=fill.to(device),
    )
    assert out.dtype == torch.float32 and valid.dtype == torch.bool
    assert out.shape == (2, 3, H, W) and valid.shape == (2, 1, H, W)
    out, valid = out.cpu(), valid.cpu()
    assert torch.equal(valid, depth > 0)  # every measured pixel, and no hole
    torch.testing.assert_close(out * valid, image * valid, atol=1e-4, rtol=0)
    assert torch.equal(out * ~valid, fill[:, :, None, None].expand_as(out) * ~valid)


def scene_pair(shift=(0.06, -0.03, 0.04), axis_angle=(0.02, -0.05, 0.01)):
    """Two cameras of the scene: A at the world origin, B moved by ``B_from_A``."""
    K = intrinsics(525.0)
    world_from_A = torch.eye(4).double()
    A_from_B = rigid(axis_angle, shift)
    return K, world_from_A, A_from_B


def test_warp_matches_the_moved_camera_and_round_trip(device):
    K, world_from_A, A_from_B = scene_pair()
    image_A, depth_A = render(world_from_A, K)
    image_B, depth_B = render(world_from_A @ A_from_B, K)
    B_from_A = torch.linalg.inv(A_from_B)
    Kb, imA, dA, dB = batch(K, image_A, depth_A, depth_B, device=device)
    out_B, valid_B = warp_view(imA, dA, Kb, batch(B_from_A, device=device)[0])
    err = (out_B[0].cpu().double() - image_B).abs().amax(0, keepdim=True)
    # The true view from B, wherever the warp says B's pixel is seen by A: bilinear
    # resampling of the ~20-pixel-period texture is accurate to ~1e-2; a pixel taken from the
    # wrong surface (box vs plane) would be off by 1 in the blue channel.
    assert valid_B.float().mean() > 0.75
    assert err[valid_B[0].cpu()].max() < 0.03
    # A -> B -> A, with B's true depth where the first warp is valid. The first warp's
    # validity travels along as a fourth channel: a pixel is visible in both views where the
    # second warp is valid and sampled only valid pixels of the first.
    stack = torch.cat([out_B, valid_B.float()], 1)
    back, valid_A = warp_view(stack, dB * valid_B, Kb, batch(A_from_B, device=device)[0])
    back, valid_A = back[0, :3].cpu().double(), valid_A[0].cpu() & (back[0, 3:].cpu() > 0.999)
    assert valid_A.float().mean() > 0.6
    err = (back - image_A).abs().amax(0, keepdim=True)[valid_A]
    assert err.max() < 0.04 and err.mean() < 0.01


def covisible(world_from_A, world_from_B, K) -> torch.Tensor:
    """``(1, H, W)`` bool: B's pixels whose surface point A sees (inside A's image, unoccluded)."""
    z_B, X = raycast(world_from_B, K, pixel_grid())
    x_A = (torch.linalg.inv(world_from_A) @ torch.cat([X, torch.ones_like(X[:, :1])], 1).T)[:3]
    uv = ((K @ x_A)[:2] / x_A[2]).T
    inside = (uv >= 0).all(-1) & (uv[:, 0] <= W - 1) & (uv[:, 1] <= H - 1) & (x_A[2] > 0)
    z_A, _ = raycast(world_from_A, K, uv)
    seen = inside & ((z_A - x_A[2]).abs() < 1e-6 * x_A[2]) & torch.isfinite(z_B)
    return seen.reshape(1, H, W)


def test_warp_marks_occluded_and_outside_pixels_invalid(device):
    # A large sideways move: the box hides part of the plane A saw, uncovers plane A did
    # not see, and part of B's view lies outside A's image.
    K, world_from_A, A_from_B = scene_pair(shift=(0.35, 0.0, 0.0), axis_angle=(0, 0, 0))
    image_A, depth_A = render(world_from_A, K)
    image_B, _ = render(world_from_A @ A_from_B, K)
    seen = covisible(world_from_A, world_from_A @ A_from_B, K)
    Kb, imA, dA, B_from_A = batch(K, image_A, depth_A, torch.linalg.inv(A_from_B), device=device)
    fill = torch.tensor([0.25, 0.5, 0.75])
    out, valid = warp_view(imA, dA, Kb, B_from_A, fill=fill.to(device))
    out, valid = out[0].cpu().double(), valid[0].cpu()
    # Valid pixels are (up to a few edge pixels, < 3%: 13 of 632, 2.1%, on this 2-core x86_64
    # VM with torch 2.14.1, where float rounding at the box's silhouette decides them) those B
    # shares with A, and cover > 95% of them; their colour is B's true colour.
    assert 0.5 < seen.float().mean() < 0.9
    assert (valid & ~seen).sum() <= 0.03 * valid.sum()
    assert (seen & ~valid).sum() <= 0.05 * seen.sum()
    assert (out - image_B).abs().amax(0, keepdim=True)[valid].max() < 0.03
    assert torch.equal(out[:, ~valid[0]], fill[:, None].double().expand(3, int((~valid).sum())))
    # Without the depth checks, plane pixels hidden in A behind the box pass as valid and
    # take the box's (blue) colour: the scene does exercise the occlusion check.
    unchecked_out, unchecked = warp_view(imA, dA, Kb, B_from_A, depth_tolerance=math.inf)
    wrong = (unchecked_out[0].cpu().double() - image_B).abs().amax(0, keepdim=True)
    assert wrong[unchecked[0].cpu()].max() > 0.5


def label_case(label_from_color: torch.Tensor):
    """Render from the colour camera of a label, warp by a random motion, return the pieces."""
    # The colour camera at the origin turned about its optical axis (it still sees the
    # scene); the label camera is where label_from_color puts it.
    world_from_color = rigid((0.0, 0.0, 0.5), (0.0, 0.0, 0.0))
    world_from_label = world_from_color @ torch.linalg.inv(label_from_color)
    K = intrinsics(525.0)
    g = torch.Generator().manual_seed(3)
    dst_from_src = random_perturbation(g, 1, 0.02, 15.0, dtype=torch.float64)[0]
    return K, world_from_label, world_from_color, dst_from_src


@pytest.mark.parametrize(
    "label_from_color",
    [
        torch.eye(4).double(),
        torch.linalg.inv(rigid((0.004, -0.008, 0.003), (0.025, 0.002, -0.003))),
    ],
    ids=["identity", "kinect"],
)
def test_label_of_warped_view_is_the_moved_camera(label_from_color, device):
    K, world_from_label, world_from_color, dst_from_src = label_case(label_from_color)
    q, t = (
        x.double()
        for x in moved_label(*matrix_to_pose(world_from_label), dst_from_src, label_from_color)
    )
    new_color = pose_to_matrix(q, t) @ label_from_color  # world_from_newcolor
    # Warp an image of the source pixel coordinates: the result holds, at each valid
    # destination pixel, the (sub-pixel) source position the warp took it from.
    image, depth = render(world_from_color, K)
    coords = pixel_grid().T.reshape(2, H, W)
    coords = torch.cat([coords, torch.zeros(1, H, W).double()])
    Kb, cb, db, Tb = batch(K, coords, depth, dst_from_src, device=device)
    out, valid = warp_view(cb, db, Kb, Tb)
    valid = valid[0, 0].cpu().reshape(-1)
    src_uv = out[0, :2].cpu().double().reshape(2, -1).T[valid]
    assert valid.float().mean() > 0.6
    _, X = raycast(world_from_color, K, src_uv)  # the world points the warp moved
    dst_uv = pixel_grid()[valid]  # ... to these pixels

    def reprojection_error(world_from_cam):
        x = (torch.linalg.inv(world_from_cam) @ torch.cat([X, torch.ones_like(X[:, :1])], 1).T)[:3]
        uv = (K @ x)[:2] / x[2]
        return (uv.T - dst_uv).norm(dim=-1).max()

    # The splat moves a destination depth by up to a pixel along the surface; with a 2 cm
    # shift that moves the sampled source position by < 0.01 px (measured: 0.003).
    assert reprojection_error(new_color) < 0.01
    # The warped image is the true view from the new label's colour camera.
    new_image, _ = render(new_color, K)
    out, valid = warp_view(batch(image, device=device)[0], db, Kb, Tb)
    err = (out[0].cpu().double() - new_image).abs().amax(0, keepdim=True)
    assert err[valid[0].cpu()].max() < 0.03
    # The naive label (ignoring label_from_color) misplaces the moved colour camera by
    # (I - R) c ~ 9 deg x 2.5 cm ~ 4 mm: 0.04 px here, detectable for the Kinect case.
    naive = moved_pose(world_from_label, dst_from_src) @ label_from_color
    if not torch.equal(label_from_color, torch.eye(4).double()):
        assert reprojection_error(naive) > 0.03


def test_moved_pose_formula_and_batching(device):
    g = torch.Generator().manual_seed(1)
    M = random_perturbation(g, 5, 0.1, 20.0, device=device)
    C = rigid((0.01, 0.0, 0.02), (0.025, 0.0, 0.0)).float().to(device)
    T = pose_to_matrix(torch.randn(5, 4, generator=g), torch.randn(5, 3, generator=g)).to(device)
    expected = T @ C @ torch.linalg.inv(M) @ torch.linalg.inv(C)
    torch.testing.assert_close(moved_pose(T, M, C), expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(moved_pose(T, M), T @ torch.linalg.inv(M), atol=1e-5, rtol=0)
    q, t = moved_label(*matrix_to_pose(T), M, C)
    assert q.shape == (5, 4) and t.shape == (5, 3) and bool((q[:, 0] >= 0).all())
    torch.testing.assert_close(pose_to_matrix(q, t), expected, atol=1e-5, rtol=0)


def test_random_perturbation_bounds_and_seed(device):
    M = random_perturbation(torch.Generator().manual_seed(0), 1000, 0.05, 10.0, device=device)
    assert M.shape == (1000, 4, 4) and M.dtype == torch.float32 and M.device.type == device.type
    M = M.cpu().double()
    R, t = M[:, :3, :3], M[:, :3, 3]
    torch.testing.assert_close(
        R @ R.mT, torch.eye(3).double().expand(1000, 3, 3), atol=1e-5, rtol=0
    )
    shift = t.norm(dim=-1)  # |centre offset| = |t| for a rigid motion
    angle = torch.rad2deg(torch.arccos(((R.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1)))
    assert shift.max() <= 0.05 + 1e-6 and shift.max() > 0.045 and shift.min() < 0.005
    assert angle.max() <= 10.0 + 1e-2 and angle.max() > 9.0
    again = random_perturbation(torch.Generator().manual_seed(0), 1000, 0.05, 10.0)
    torch.testing.assert_close(again.double(), M, atol=1e-6, rtol=0)
    # perturbation(): the moved camera's centre is `shift` in the original frame.
    shift = torch.tensor([[0.1, -0.2, 0.3]])
    M = perturbation(shift, torch.tensor([[0.0, 0.2, 0.0]]))
    centre = torch.linalg.inv(M)[0, :3, 3]
    torch.testing.assert_close(centre, shift[0], atol=1e-6, rtol=0)


def test_register_depth_matches_analytic_colour_depth(device):
    # Depth camera = world; colour camera 2.5 cm to its side, turned ~0.6 deg (Kinect-like).
    K_d, K_c = intrinsics(585.0), intrinsics(525.0)
    color_from_depth = rigid((0.003, -0.009, 0.002), (-0.025, 0.001, 0.002))
    _, depth = render(torch.eye(4).double(), K_d, box=False)
    _, truth = render(torch.linalg.inv(color_from_depth), K_c, box=False)
    d, Kd, Kc, T = batch(depth, K_d, K_c, color_from_depth, device=device)
    reg = register_depth(d, Kd, Kc, T, (H, W))[0].cpu().double()
    covered = reg > 0
    assert covered.float().mean() > 0.7  # the depth camera sees (525/585)^2 ~ 80% of it
    # Rounding to the nearest pixel picks a point within half a pixel of the pixel centre:
    # bound the error by the analytic depth's largest change over that half-pixel square
    # (its corners, +10%); truncating instead of rounding breaks this bound.
    world_from_color = torch.linalg.inv(color_from_depth)
    bound = (
        torch.stack(
            [
                (
                    raycast(world_from_color, K_c, pixel_grid() + torch.tensor(c), box=False)[0]
                    - truth.reshape(-1)
                ).abs()
                for c in ((0.5, 0.5), (0.5, -0.5), (-0.5, 0.5), (-0.5, -0.5))
            ]
        )
        .amax(0)
        .reshape(1, H, W)
    )
    err = (reg - truth).abs()
    assert bool((err[covered] <= 1.1 * bound[covered] + 1e-5).all())
    assert err[covered].max() > 0  # not trivially exact


def test_register_depth_nearest_surface_wins(device):
    # f = 10, colour camera 0.1 m along +x (batch 0) or -x (batch 1) of the depth camera:
    # a point at depth z seen at colour column uc sits at depth column uc +- f b / z.
    # Column uc +- 2 at 0.5 m and uc +- 1 at 1.0 m both land on colour column uc = 10.
    K = torch.tensor([[10.0, 0, 15.5], [0, 10.0, 11.5], [0, 0, 1]]).expand(2, 3, 3)
    depth = torch.zeros(2, 1, H, W)
    depth[0, 0, 5, 12], depth[0, 0, 5, 11] = 0.5, 1.0  # nearer one at the higher index
    depth[1, 0, 5, 8], depth[1, 0, 5, 9] = 0.5, 1.0  # nearer one at the lower index
    color_from_depth = torch.eye(4).repeat(2, 1, 1)
    color_from_depth[0, 0, 3], color_from_depth[1, 0, 3] = -0.1, 0.1
    reg = register_depth(*(x.to(device) for x in (depth, K, K, color_from_depth)), (H, W)).cpu()
    for b in range(2):
        assert reg[b, 0, 5, 10] == 0.5
        assert int((reg[b] > 0).sum()) == 1  # the farther point is hidden, nothing else hit


def test_fill_depth_holes():
    depth = torch.full((1, 1, 8, 8), 2.0)
    depth[0, 0, 3, 3] = 0  # a crack
    depth[0, 0, :, 6:] = 0  # a wide hole at the border
    filled = fill_depth_holes(depth, 3)
    assert filled[0, 0, 3, 3] == 2.0
    assert bool((filled[0, 0, :, 6:] == 0).all())  # at most 3 of 8 neighbours measured
    assert torch.equal(fill_depth_holes(depth, 1), depth)
    with pytest.raises(ValueError, match="hole_size"):
        fill_depth_holes(depth, 2)


def test_module_imports_only_torch_kornia_geometry_shapes():
    # Statically (a subprocess import costs seconds): hgloc.views, and the hgloc modules it
    # imports, import nothing beyond the standard library, torch, kornia, geometry and shapes.
    import hgloc
    import hgloc.core.shapes
    import hgloc.geometry

    allowed = set(sys.stdlib_module_names) | {"torch", "kornia"}
    for module in (views, hgloc.geometry, hgloc.core.shapes, hgloc):
        tree = ast.parse(Path(module.__file__).read_text())
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        bad = {m for m in names if m.split(".")[0] not in allowed}
        bad -= {"hgloc.geometry", "hgloc.core.shapes"}
        assert not bad, (module.__name__, bad)
