"""HashGrid against a direct per-corner implementation, and its gradient."""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F

from sparsepose_method.model.encodings import HashGrid

PRIMES = (1, 2654435761, 805459861)


def reference_hash_grid(grid: HashGrid, points: torch.Tensor) -> torch.Tensor:
    """Instant-NGP's encoding written corner by corner (slow, obviously right)."""
    out = []
    table = grid.hash_table
    for level in range(grid.num_levels):
        res = int(grid.resolutions[level])
        scaled = points * res
        lower = torch.floor(scaled).long()
        frac = scaled - lower
        acc = torch.zeros(len(points), grid.features_per_level)
        for corner in itertools.product((0, 1), repeat=3):
            c = lower + torch.tensor(corner)
            if (res + 1) ** 3 <= grid.table_size:
                idx = c[:, 0] + c[:, 1] * (res + 1) + c[:, 2] * (res + 1) ** 2
            else:
                idx = ((c[:, 0] * PRIMES[0]) ^ (c[:, 1] * PRIMES[1]) ^ (c[:, 2] * PRIMES[2])) % grid.table_size
            w = torch.ones(len(points))
            for axis in range(3):
                w = w * (frac[:, axis] if corner[axis] else 1 - frac[:, axis])
            acc = acc + w[:, None] * table[idx + level * grid.table_size]
        out.append(acc)
    return torch.cat(out, dim=-1)


def test_hash_grid_matches_reference_on_dense_and_hashed_levels():
    torch.manual_seed(0)
    grid = HashGrid(num_levels=5, min_res=4, max_res=200, log2_hashmap_size=11, features_per_level=3, init_scale=1.0)
    assert grid.dense_levels.tolist() == [True, True, False, False, False]
    points = torch.rand(300, 3)
    torch.testing.assert_close(grid(points), reference_hash_grid(grid, points), atol=1e-5, rtol=1e-5)
    assert grid(points.reshape(10, 30, 3)).shape == (10, 30, 15)


def test_dense_level_is_trilinear_interpolation():
    grid = HashGrid(num_levels=1, min_res=6, max_res=6, log2_hashmap_size=10, features_per_level=2, init_scale=1.0)
    vertices = 7
    volume = grid.hash_table.detach()[: vertices**3].reshape(vertices, vertices, vertices, 2).permute(3, 0, 1, 2)[None]
    points = torch.rand(200, 3)
    expected = F.grid_sample(volume, (points * 2 - 1)[None, None, None], align_corners=True)[0, :, 0, 0].T
    torch.testing.assert_close(grid(points), expected, atol=1e-6, rtol=1e-5)


def test_gradient_matches_reference():
    torch.manual_seed(1)
    grid = HashGrid(num_levels=3, min_res=4, max_res=64, log2_hashmap_size=8, features_per_level=2, init_scale=1.0)
    points = torch.rand(100, 3)
    weights = torch.randn(100, 6)
    (grid(points) * weights).sum().backward()
    fast = grid.hash_table.grad.clone()
    grid.hash_table.grad = None
    (reference_hash_grid(grid, points) * weights).sum().backward()
    torch.testing.assert_close(fast, grid.hash_table.grad, atol=1e-5, rtol=1e-5)


def test_first_levels_only_are_the_full_grid_with_the_rest_zeroed():
    """Looking up K of L levels gives exactly the full encoding with levels K.. set to 0, and exactly its
    gradient under that mask (dense and hashed levels both cut)."""
    torch.manual_seed(2)
    grid = HashGrid(num_levels=5, min_res=4, max_res=200, log2_hashmap_size=11, features_per_level=3, init_scale=1.0)
    points = torch.rand(200, 3)
    upstream = torch.randn(200, 15)
    assert torch.count_nonzero(grid(points, num_levels=0)) == 0  # nothing looked up, nothing to train
    for levels in (1, 2, 4, 5, 9):
        mask = (torch.arange(5) < levels).float().repeat_interleave(3)
        grid.hash_table.grad = None
        full = grid(points) * mask
        (full * upstream).sum().backward()
        expected_grad = grid.hash_table.grad.clone()
        grid.hash_table.grad = None
        cut = grid(points, num_levels=levels)
        (cut * upstream).sum().backward()
        assert torch.equal(cut, full.detach()), levels
        torch.testing.assert_close(grid.hash_table.grad, expected_grad, atol=0, rtol=0)


def test_annealed_encoding_looks_up_only_the_levels_its_mask_opens(monkeypatch):
    from sparsepose_method.model.encodings import AnnealedHashEncoding

    torch.manual_seed(3)
    encoding = AnnealedHashEncoding(num_levels=6, min_res=4, max_res=128, log2_hashmap_size=10, features_per_level=2)
    encoding.set_active_bands(2.5, "cosine")  # levels 0, 1 open, 2 partly, 3.. closed
    assert encoding.active_levels() == 3
    asked = []
    original = HashGrid.forward
    monkeypatch.setattr(HashGrid, "forward", lambda self, x, num_levels=None: asked.append(num_levels) or original(self, x, num_levels))
    points = torch.rand(50, 3)
    out = encoding(points)
    assert asked == [3]
    reference = original(encoding.grid, points) * encoding.band_weights.repeat_interleave(2)
    torch.testing.assert_close(out, reference, atol=0, rtol=0)
    encoding.set_active_bands(0.0, "cosine")
    assert encoding.active_levels() == 0 and torch.count_nonzero(encoding(points)) == 0
