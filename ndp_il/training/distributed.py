"""Data-parallel training under Hugging Face ``accelerate``: shards, all-reduced gradients.

Notation: ``W`` processes (``WORLD_SIZE``), this one rank ``r`` (rank 0 the main process);
a global batch ``b`` of ``B`` sample indices (the loop's, from the epoch's permutation of
``(seed, epoch)``); rank ``r`` takes ``b[r::W]``, ``n_r`` of them.

How a step runs on ``W`` processes: each computes its loss ``l_r`` on its share, scaled by
``n_r W / B`` so that the mean over ranks is the loss of the whole batch (exactly so for a
per-sample mean; the masked losses of the robot policies normalise by the unmasked count of
their own share, a small difference the tests bound), back-propagates, and the gradients
are averaged over the ranks (one flat all-reduce) before every rank takes the same optimiser
step. The weights start equal (same seed; rank 0's are broadcast to be sure) and stay equal,
so any rank's model is the model; rank 0 alone writes checkpoints, metrics and curves and
shows the progress bar. The data order depends only on ``(seed, epoch)``, so a run resumes in
any number of processes, and the checkpoint format is the one-process one.

Decisions: gradients are all-reduced by hand rather than through
``torch.nn.parallel.DistributedDataParallel``, because the loop calls ``model.loss(batch)``,
not ``forward`` (DDP synchronises only what runs through its ``forward``), and one flat
all-reduce per step is what DDP would do for these small models anyway. ``accelerate`` makes
the process group (gloo on CPU, NCCL on GPUs), picks each rank's device and runs mixed
precision: ``--mixed-precision bf16`` is its autocast, on CUDA and on CPU alike (on CPU
accelerate runs ``torch.autocast("cpu", torch.bfloat16)``; parameters, optimiser and
checkpoints stay float32). A one-process run without mixed precision does not touch
accelerate at all, so its losses are those of the plain loop, bit for bit.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import torch

from ndp_il.core.errors import OptionError, param
from ndp_il.core.processes import process_count

MIXED_PRECISION = ("no", "bf16", "fp16")


@dataclass
class Processes:
    """The processes a run trains on (one, or an ``accelerate`` launch's)."""

    accelerator: Any | None
    rank: int
    world: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """Whether this process writes (rank 0)."""
        return self.rank == 0

    def share(self, index: torch.Tensor) -> tuple[torch.Tensor, float]:
        """This rank's part of a global batch and the weight of its loss (``n_r W / B``).

        A rank whose part is empty (a last batch smaller than ``W``) takes the batch's first
        sample with weight 0, so that every rank still joins the all-reduce.
        """
        if self.world == 1:
            return index, 1.0
        mine = index[self.rank::self.world]
        if len(mine) == 0:
            return index[:1], 0.0
        return mine, len(mine) * self.world / len(index)

    def autocast(self):
        """The context of a forward pass (accelerate's mixed precision, if any)."""
        if self.accelerator is None:
            return contextlib.nullcontext()
        return self.accelerator.autocast()

    def backward(self, loss: torch.Tensor) -> None:
        """Back-propagate (through accelerate's gradient scaler, if any)."""
        if self.accelerator is None:
            loss.backward()
        else:
            self.accelerator.backward(loss)

    def average_gradients(self, model: torch.nn.Module, loss: float) -> float:
        """Average the gradients and the loss over the ranks (one flat all-reduce).

        Returns:
            The mean of the ranks' (weighted) losses: the loss of the whole batch. NaN on
            every rank when any rank's loss or gradient is not finite, so all stop together.
        """
        if self.world == 1:
            return loss
        params = [p for p in model.parameters() if p.requires_grad]
        for p in params:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        flat = torch.cat([torch.tensor([loss], dtype=params[0].grad.dtype,
                                       device=params[0].grad.device),
                          *[p.grad.reshape(-1) for p in params]])
        flat = self.accelerator.reduce(flat, reduction="mean")
        start = 1
        for p in params:
            n = p.numel()
            p.grad.copy_(flat[start:start + n].view_as(p))
            start += n
        finite = bool(torch.isfinite(flat).all())
        return float(flat[0]) if finite else float("nan")

    def broadcast_weights(self, model: torch.nn.Module) -> None:
        """Make every rank's weights rank 0's."""
        if self.world == 1:
            return
        import torch.distributed as dist

        with torch.no_grad():
            for tensor in [*model.parameters(), *model.buffers()]:
                dist.broadcast(tensor.data, src=0)



def check_processes(device: str, mixed_precision: str = "no") -> None:
    """Refuse (one line) a mixed precision :func:`launch_processes` cannot run on ``device``.

    Raises:
        NdpError: For an unknown mode, or fp16 on the CPU (accelerate has no CPU fp16).
    """
    if mixed_precision not in MIXED_PRECISION:
        raise OptionError(f"unknown {param('mixed_precision')} {mixed_precision!r}; choose one of "
                       f"{', '.join(MIXED_PRECISION)}")
    if mixed_precision == "fp16" and not device.startswith("cuda"):
        raise OptionError(f"{param('mixed_precision', 'fp16')} needs CUDA; on the CPU accelerate "
                          f"offers bf16")


def launch_processes(device: str, mixed_precision: str = "no") -> Processes:
    """The run's processes: accelerate's when launched on several or in mixed precision.

    Args:
        device: ``cpu`` or ``cuda[:i]`` (the loop's ``--device``): with accelerate, ``cpu``
            keeps every rank on the CPU and ``cuda`` gives each rank its own GPU.
        mixed_precision: ``no``, ``bf16`` or ``fp16`` (accelerate's; fp16 needs CUDA).

    Raises:
        NdpError: For an unknown mode, or fp16 on the CPU (accelerate has no CPU fp16).
    """
    check_processes(device, mixed_precision)
    on_cpu = not device.startswith("cuda")
    if process_count() == 1 and mixed_precision == "no":
        return Processes(None, 0, 1, torch.device(device))
    from accelerate import Accelerator

    accelerator = Accelerator(cpu=on_cpu, mixed_precision=mixed_precision)
    return Processes(accelerator, accelerator.process_index, accelerator.num_processes,
                     accelerator.device)
