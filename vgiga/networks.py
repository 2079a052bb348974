"""Network building blocks: GIGA's tri-plane ConvONet encoder and local implicit decoders.

Coordinates: every query point is in the normalised cube of `vgiga_proto.grid`
(p_n = p / (R v) - 0.5, in [-0.5, 0.5]^3). Feature planes are sampled with
`grid_sample(align_corners=False)`, so the query at voxel centre i lands on the centre
of feature cell i exactly (the one voxel convention, no half-voxel shift).
Pure PyTorch (the scatter-mean of the original is a mean over the collapsed axis, which
is the same thing for a 40^3 grid onto 40^2 planes; docs/model_core.md, 'Networks').
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 (the PyTorch idiom)
from torch import nn

# Plane name -> (kept axes of the (x, y, z) volume, in the order of the plane tensor's
# (H, W) dims). The plane tensor is (B, C, A, B) for kept axes (a, b).
PLANES: tuple[tuple[str, tuple[int, int]], ...] = (("xz", (0, 2)), ("xy", (0, 1)), ("yz", (1, 2)))


class UNet2d(nn.Module):
    """GIGA's 2D U-Net (docs/model_core.md): `depth` levels, start filters doubling per level,
    transposed-conv upsampling, concat skips, final 1x1 conv (in_ch -> out_ch)."""

    def __init__(self, in_ch: int, out_ch: int, depth: int, start_filters: int) -> None:
        super().__init__()
        self.down = nn.ModuleList()
        ch = in_ch
        chans = []
        for level in range(depth):
            out = start_filters * 2**level
            self.down.append(_double_conv(ch, out))
            chans.append(out)
            ch = out
        self.up_convs = nn.ModuleList()
        self.up_blocks = nn.ModuleList()
        for level in reversed(range(depth - 1)):
            out = chans[level]
            self.up_convs.append(nn.ConvTranspose2d(ch, out, kernel_size=2, stride=2))
            self.up_blocks.append(_double_conv(2 * out, out))
            ch = out
        self.final = nn.Conv2d(ch, out_ch, kernel_size=1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.xavier_normal_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, block in enumerate(self.down):
            x = block(x)
            if i < len(self.down) - 1:
                skips.append(x)
                x = F.max_pool2d(x, 2)
        for up, block in zip(self.up_convs, self.up_blocks, strict=True):
            x = up(x)
            x = block(torch.cat([x, skips.pop()], dim=1))
        return self.final(x)


def _double_conv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1), nn.ReLU(inplace=True),
    )


class TriPlaneEncoder(nn.Module):
    """TSDF (B, R, R, R) in the wire encoding -> feature planes (3, B, C, R, R).

    conv_in (3x3x3, 1 -> C, ReLU) per voxel, mean over the collapsed axis for each of the
    planes xz, xy, yz, then the 2D U-Net. With `shared_unet` one U-Net (GIGA's code)
    serves the three planes as one batch of 3B images; otherwise three U-Nets (GIGA's
    paper).
    """

    def __init__(self, c_dim: int, unet_depth: int, start_filters: int, shared_unet: bool):
        super().__init__()
        self.c_dim = c_dim
        self.conv_in = nn.Conv3d(1, c_dim, 3, padding=1)
        n = 1 if shared_unet else 3
        self.unets = nn.ModuleList(
            UNet2d(c_dim, c_dim, unet_depth, start_filters) for _ in range(n)
        )
        self.inference_kernels = False

    def use_inference_kernels(self) -> None:
        """Switch to the faster CPU kernels for inference (the same maths; the inference
        pipeline turns them on): the U-Net weights in the channels-last (NHWC) layout,
        which oneDNN's 2D convolutions run 1.3-1.6x faster on this project's CPUs (the
        planes come out channels-last too), and conv_in through oneDNN (`_conv_in`)."""
        for unet in self.unets:
            unet.to(memory_format=torch.channels_last)
        self.inference_kernels = True

    def _conv_in(self, x: torch.Tensor) -> torch.Tensor:
        """conv_in, through oneDNN directly at inference on CPU: for this one-channel
        3x3x3 convolution PyTorch picks its im2col fallback (slow_conv3d, ~3 ms on the
        development machine) where oneDNN takes ~1 ms for the same values."""
        c = self.conv_in
        if (self.inference_kernels and x.device.type == "cpu" and x.dtype == torch.float32
                and not torch.is_grad_enabled() and torch.backends.mkldnn.is_available()
                and torch.backends.mkldnn.enabled):
            return torch.mkldnn_convolution(x.contiguous(), c.weight, c.bias, c.padding,
                                            c.stride, c.dilation, c.groups)
        return c(x)

    def forward(self, tsdf: torch.Tensor) -> torch.Tensor:
        feat = self._conv_in(tsdf.unsqueeze(1)).relu_()  # (B, C, X, Y, Z)
        # Mean over the dropped axis: xz drops y (dim 3), xy drops z (4), yz drops x (2).
        planes = [feat.mean(dim=3), feat.mean(dim=4), feat.mean(dim=2)]
        if self.inference_kernels:
            planes = [p.contiguous(memory_format=torch.channels_last) for p in planes]
        if len(self.unets) == 1:
            b = tsdf.shape[0]
            out = self.unets[0](torch.cat(planes, dim=0))
            return out.view(3, b, *out.shape[1:])
        return torch.stack([u(p) for u, p in zip(self.unets, planes, strict=True)])


def sample_planes(planes: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Bilinear features of `points` (B, N, 3) (normalised coords) from planes
    (3, B, C, R, R) -> (B, N, 3C), planes concatenated in the order xz, xy, yz."""
    feats = []
    for p, (_, (a, b)) in enumerate(PLANES):
        # grid_sample's grid[..., 0] indexes W (kept axis b), grid[..., 1] indexes H (a).
        g = torch.stack([points[..., b], points[..., a]], dim=-1).unsqueeze(1) * 2.0
        f = F.grid_sample(planes[p], g, mode="bilinear", padding_mode="border",
                          align_corners=False)  # (B, C, 1, N)
        feats.append(f.squeeze(2))
    return torch.cat(feats, dim=1).transpose(1, 2)


class ResBlock(nn.Module):
    """Fully connected residual block y = h + L2(relu(L1(relu(h)))), L2 zero-initialised."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.fc0 = nn.Linear(size, size)
        self.fc1 = nn.Linear(size, size)
        nn.init.zeros_(self.fc1.weight)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.fc1(F.relu(self.fc0(F.relu(h))))


class LocalDecoder(nn.Module):
    """ConvONet local decoder (docs/model_core.md) with an optional extra input (the latent z).

    h = Linear(p); per block i: [h += Linear(z) when i == z_block;] h = ResBlock_i(h +
    Linear_i(c)); out = Linear(relu(h)). `p` is (.., 3) normalised, `c` the (.., 3C) plane
    features, `z` the (.., latent) extra input. `z_block` (0: at the input, as ConvONet's
    conditioning) is the block before which z enters: the blocks before it see the centre
    only. Everything that does not depend on z (the feature projections Linear_i(c),
    Linear(p) and the first `z_block` blocks) is computed once per point by `project`, so
    that `run_projected` can evaluate many z per point (the factored form used at
    inference).
    """

    def __init__(self, c_in: int, hidden: int, n_blocks: int, out_dim: int, z_dim: int = 0,
                 z_block: int = 0):
        super().__init__()
        if not 0 <= z_block < n_blocks:
            raise ValueError(f"z_block must be in [0, {n_blocks - 1}], got {z_block}")
        self.fc_p = nn.Linear(3, hidden)
        self.fc_z = nn.Linear(z_dim, hidden, bias=False) if z_dim > 0 else None
        self.z_block = z_block
        self.fc_c = nn.ModuleList(nn.Linear(c_in, hidden) for _ in range(n_blocks))
        self.blocks = nn.ModuleList(ResBlock(hidden) for _ in range(n_blocks))
        self.fc_out = nn.Linear(hidden, out_dim)

    def forward(self, p: torch.Tensor, c: torch.Tensor, z: torch.Tensor | None = None):
        if self.fc_z is not None and z is None:
            raise ValueError("this decoder needs a latent input z")
        h = self.fc_p(p)
        for i, (fc_c, block) in enumerate(zip(self.fc_c, self.blocks, strict=True)):
            if i == self.z_block and self.fc_z is not None:
                h = h + self.fc_z(z)
            h = block(h + fc_c(c))
        return self.fc_out(F.relu(h))

    def cell_tables(self, planes: torch.Tensor) -> torch.Tensor:
        """Every block's Linear(c) split over the planes of one scene's planes (3, C, R, R):
        (3, R^2, K * H), row i_a * R + i_b of plane p holding that cell's share (bias not
        included). At a voxel centre, which lands on one cell of each plane, Linear_i(c)
        is the sum of its three rows plus the bias: three small matmuls per scene instead
        of one (N, 3C) x (3C, K * H) per query (`centre_logits`)."""
        n_planes, c_dim, r, _ = planes.shape
        w = torch.cat([fc.weight for fc in self.fc_c], dim=0)  # (K * H, 3C)
        cells = planes.permute(0, 2, 3, 1).reshape(n_planes, r * r, c_dim)
        return torch.stack([cells[p] @ w[:, p * c_dim:(p + 1) * c_dim].t()
                            for p in range(n_planes)])

    def centre_logits(self, tables: torch.Tensor, index: torch.Tensor, r: int) -> torch.Tensor:
        """The decoder without a latent input at voxel centres `index` (N, 3) of an R^3
        grid, from `cell_tables` -> (N, out_dim): the same maths as `forward` at the
        centres' normalised coordinates and plane features."""
        if self.fc_z is not None:
            raise ValueError("centre_logits evaluates a decoder without a latent input")
        hidden = self.fc_p.out_features
        k = len(self.fc_c)
        proj = torch.cat([fc.bias for fc in self.fc_c]).expand(index.shape[0], k * hidden)
        for p, (_, (a, b)) in enumerate(PLANES):
            proj = proj + tables[p].index_select(0, index[:, a] * r + index[:, b])
        h = self.fc_p((index.to(tables.dtype) + 0.5) / r - 0.5)
        proj = proj.view(-1, k, hidden)
        for i, block in enumerate(self.blocks):
            h = block(h + proj[:, i])
        return self.fc_out(F.relu(h))

    def project(self, p: torch.Tensor, c: torch.Tensor,
                z_mean: torch.Tensor | None = None) -> torch.Tensor:
        """Latent-independent terms (n_blocks - z_block + 1, N, hidden) for
        `run_projected`, term-major (each term's (N, hidden) rows contiguous).

        Term j < n_blocks - z_block is what is added to h before block z_block + j:
        Linear(c) of that block, plus the previous block's output bias (j > 0), plus
        (j = 0) the output of the blocks before z_block (Linear(p) when z_block = 0) and
        Linear_z(z_mean) when a latent mean is given (then `run_projected` takes
        z - z_mean). The last term is the last block's output bias."""
        k0 = self.z_block
        k = len(self.fc_c) - k0
        n = c.shape[0]
        hidden = self.fc_p.out_features
        h = self.fc_p(p)
        for fc_c, block in zip(self.fc_c[:k0], self.blocks[:k0], strict=True):
            h = block(h + fc_c(c))
        # one (N, F) x (F, K * H) matmul instead of K thin ones, then term-major
        w = torch.cat([fc.weight for fc in self.fc_c[k0:]], dim=0)
        b = torch.cat([fc.bias for fc in self.fc_c[k0:]], dim=0)
        proj = c.new_empty(k + 1, n, hidden)
        proj[:k] = torch.addmm(b, c, w.t()).view(n, k, hidden).transpose(0, 1)
        proj[0] += h
        if z_mean is not None:
            assert self.fc_z is not None
            proj[0].addmm_(z_mean, self.fc_z.weight.t())
        if k > 1:
            proj[1:k] += torch.stack([blk.fc1.bias for blk in self.blocks[k0:-1]]).unsqueeze(1)
        proj[k] = self.blocks[-1].fc1.bias
        return proj

    def run_projected(self, proj: torch.Tensor, eps: torch.Tensor, scale: torch.Tensor,
                      out: torch.Tensor | None = None) -> torch.Tensor:
        """Evaluate the latent inputs z = scale * eps, eps (N, S, latent) and scale (N,
        latent) per point, against `project`'s terms (K + 1, N, hidden) -> (N, S, out_dim).

        The same maths as `forward` with p and c repeated S times. Inside, the rows are
        sample-major, (S, N, hidden): adding a point's term to its S rows is then one
        broadcast over the outermost dimension (a contiguous N x hidden inner loop; the
        point-major broadcast ran 32 floats per inner loop, 4x slower), the matmuls are
        the same, done in place, and so are the results (the rows' order does not change
        any row's arithmetic)."""
        n, s, latent = eps.shape
        hidden = proj.shape[-1]
        assert self.fc_z is not None
        zs = eps.new_empty(s, n, latent)
        torch.mul(eps.transpose(0, 1), scale.unsqueeze(0), out=zs)
        flat = torch.mm(zs.view(s * n, latent), self.fc_z.weight.t())
        h = flat.view(s, n * hidden)
        relu_buf = torch.empty_like(flat)
        mid = torch.empty_like(flat)
        for j, block in enumerate(self.blocks[self.z_block:]):
            h += proj[j].reshape(1, n * hidden)
            torch.clamp_min(flat, 0.0, out=relu_buf)
            torch.addmm(block.fc0.bias, relu_buf, block.fc0.weight.t(), out=mid)
            mid.relu_()
            flat.addmm_(mid, block.fc1.weight.t())
        h += proj[-1].reshape(1, n * hidden)
        flat.relu_()
        res = torch.addmm(self.fc_out.bias, flat, self.fc_out.weight.t())
        res = res.view(s, n, self.fc_out.out_features).transpose(0, 1)
        if out is None:
            return res.contiguous()
        out.copy_(res)
        return out
