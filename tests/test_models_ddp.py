"""DDP: two gloo processes (CPU) give the same first-step gradients as one process on the full batch."""
from __future__ import annotations

import os
import socket

import pytest
import torch

from test_models_toys import toy_objects
from test_models_train import tiny_cfg
from touchgrasp.models.data import CloudDataset, collate
from touchgrasp.models.train import build_model, model_meta, step_loss


@pytest.fixture(scope="module")
def objects():
    return toy_objects(2)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank, world, port, out_dir, objects):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world))
    torch.set_num_threads(1)
    torch.distributed.init_process_group("gloo", rank=rank, world_size=world)
    grads = _first_step_grads(objects, rank, world)
    if rank == 0:
        torch.save(grads, os.path.join(out_dir, "ddp.pt"))
    torch.distributed.destroy_process_group()
    # after a DDP backward on gloo, the interpreter's own exit aborts now and then ("terminate
    # called without an active exception", SIGABRT: 1-3 in 30 with torch 2.13 on the 2-core CPU,
    # none in 60 leaving this way); everything this worker had to do is done and written
    os._exit(0)


def _first_step_grads(objects, rank, world):
    from touchgrasp.models.losses import GraspObjective

    cfg = tiny_cfg()
    ds = CloudDataset(objects, num_points=128, seed=0, samples_per_epoch=4)
    torch.manual_seed(0)
    model = build_model(cfg, model_meta(cfg, ds))
    obj = GraspObjective(ds, cfg["loss"], "cpu")
    idx = list(range(4))[rank::world]
    batch = collate([ds[i] for i in idx])
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    loss, _ = step_loss(net, batch, obj, cfg, torch.device("cpu"))
    loss.backward()
    return {k: p.grad.detach().clone() for k, p in model.named_parameters() if p.grad is not None}


def test_ddp_two_gloo_processes_match_one_process_gradients(tmp_path, objects):
    import torch.multiprocessing as mp

    single = _first_step_grads(objects, 0, 1)
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(tmp_path), objects), nprocs=2, join=True)
    ddp = torch.load(tmp_path / "ddp.pt", weights_only=True)
    assert set(ddp) == set(single)
    for k in single:
        scale = float(single[k].abs().max()) + 1e-12
        assert float((ddp[k] - single[k]).abs().max()) <= 1e-4 * scale, (k, float((ddp[k] - single[k]).abs().max()), scale)
