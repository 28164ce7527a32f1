"""Two-process (torch.distributed, gloo) training of the sparsepose pipeline on the CPU.

nerfstudio's own launcher asserts CUDA for more than one device, so this drives the same pieces it
would (process group, Trainer with world_size=2, DDP-wrapped model) from a CPU test; the GPU launcher
path is exercised by benchmarks/gpu_check.sh.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

pytestmark = [pytest.mark.slow, pytest.mark.serial]  # two processes of its own, timed steps: alone (scripts/test.sh)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _worker(rank: int, port: int, data: str, out: str, results, budget_s=None) -> None:
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", world_size=2, rank=rank)
    from conftest import tiny_trainer_config

    config = tiny_trainer_config(Path(data), Path(out), steps=8 if budget_s is None else 100_000, depth_prior="none")
    config.pipeline.progress_eval_points = 0
    config.pipeline.time_budget_s = budget_s
    # ns-train writes config.yml into the run folder before it starts the ranks; without that, every
    # rank's nerfstudio trainer races to create the folder for dataparser_transforms.json.
    config.get_base_dir().mkdir(parents=True, exist_ok=True)
    trainer = config.setup(local_rank=rank, world_size=2)
    trainer.setup()
    first_batch = trainer.pipeline.datamanager.next_train(0)[1]["indices"][:16].clone()
    trainer.train()
    model = trainer.pipeline.model
    checksum = torch.stack([p.detach().double().sum() for p in model.parameters()]).sum()
    results[rank] = {
        "checksum": float(checksum),
        "first_indices": first_batch.tolist(),
        "band_weights": model.field.position_encoding.band_weights.tolist(),
        "train_step": int(model.train_step),
        "total_steps": int(model.schedule_total_steps),
        "run_steps": int(model.run_total_steps),
    }
    dist.barrier()
    dist.destroy_process_group()


def test_two_process_training_keeps_replicas_in_sync(fern_dir: Path, tmp_path: Path):
    manager = mp.Manager()
    results = manager.dict()
    mp.spawn(_worker, args=(_free_port(), str(fern_dir), str(tmp_path), results), nprocs=2, join=True)
    a, b = results[0], results[1]
    assert a["checksum"] == pytest.approx(b["checksum"], rel=1e-6)  # DDP kept the weights identical
    assert a["first_indices"] != b["first_indices"]  # each rank samples its own rays
    assert a["band_weights"] == b["band_weights"] and a["train_step"] == b["train_step"] == 7


def test_two_process_budget_stops_every_rank_at_rank_zeros_count(fern_dir: Path, tmp_path: Path):
    """Each rank times its own steps; rank 0's iteration count is used by both, so neither waits for ever."""
    manager = mp.Manager()
    results = manager.dict()
    mp.spawn(_worker, args=(_free_port(), str(fern_dir), str(tmp_path), results, 5.0), nprocs=2, join=True)
    a, b = results[0], results[1]
    assert a["run_steps"] == b["run_steps"] > 25 and a["total_steps"] == b["total_steps"] >= a["run_steps"]
    assert a["train_step"] == b["train_step"] == a["run_steps"] - 1
    assert a["checksum"] == pytest.approx(b["checksum"], rel=1e-6)
