"""The training loop of the neural methods and what it runs under: the device, the optimiser, bf16
autocast, ``torch.compile``, and per-member log rows.

A method trains on ``resolve_device(cfg.device)``; its networks (:mod:`icrl_bench.nets`) are moved
there and its data and generators (:mod:`icrl_bench.sampling`) made there; evaluation runs on the CPU.
"""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator, Literal, Sequence

import torch

from icrl_bench.algorithms import Device  # noqa: F401 - the ``device`` field of every neural config
from icrl_bench.machine import bf16_instructions
from icrl_bench.nets import MemberPolicy, TanhGaussianPolicy


def resolve_device(name: str) -> torch.device:
    """The torch device of a ``device`` setting: ``auto`` is CUDA when torch sees one, else the CPU;
    ``cuda`` without one is a one-line error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    from icrl_bench.errors import IcrlBenchError

    if name == "cuda":
        if not torch.cuda.is_available():
            build = f"CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
            raise IcrlBenchError(f"--device cuda: torch {torch.__version__} ({build}) sees no CUDA device on this "
                                 f"machine; use --device cpu (or auto, which picks CUDA when there is one)")
        return torch.device("cuda")
    raise IcrlBenchError(f"--device {name}: choose auto, cpu or cuda")


Precision = Literal["fp32", "bf16"]  # the ``precision`` field of every neural config


def optimizer(params, lr: float, weight_decay: float = 0.0, decoupled: bool = False) -> torch.optim.Optimizer:
    """Adam / AdamW with torch's fused (or foreach) kernels: one step for every member."""
    cls = torch.optim.AdamW if decoupled else torch.optim.Adam
    try:
        return cls(params, lr=lr, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError):  # pragma: no cover - builds without fused CPU kernels
        return cls(params, lr=lr, weight_decay=weight_decay, foreach=True)


def emulated_bf16(mode: "Precision", device: str) -> str | None:
    """The warning for ``precision=bf16`` training on a CPU with no bf16 instructions, else None."""
    if mode != "bf16" or resolve_device(device).type != "cpu" or bf16_instructions():
        return None
    return ("precision=bf16 on a CPU without bf16 instructions (AVX-512 BF16 or AMX): torch emulates it, 15-21x "
            "slower than fp32 on an AVX2 machine (README, Speed); --set precision=fp32 runs at full speed here")


@contextlib.contextmanager
def precision(mode: "Precision", device: torch.device | str = "cpu") -> Iterator[None]:
    """``fp32``, or ``bf16``: bf16 autocast for matrix products on ``device``, fp32 master weights and losses."""
    if mode == "bf16":
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16):
            yield
    elif mode == "fp32":
        yield
    else:
        from icrl_bench.errors import IcrlBenchError

        raise IcrlBenchError(f"--set precision={mode}: choose fp32 or bf16")


def compiled(fn: Callable, what: str) -> Callable:
    """``fn`` through ``torch.compile`` (shapes fixed); a failure to compile is one line naming the fix."""
    fast = torch.compile(fn, dynamic=False)

    def call(*args, **kwargs):
        try:
            return fast(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - inductor's failures have no common base class
            if type(e).__name__ not in ("BackendCompilerFailed", "InductorError", "CppCompileError"):
                raise
            from icrl_bench.errors import IcrlBenchError

            first = str(e).strip().splitlines()[0][:200] if str(e).strip() else type(e).__name__
            raise IcrlBenchError(f"--set compile=true: torch.compile of {what} failed ({first}); install a C++ "
                                 f"compiler (gcc) or leave compile off") from None

    return call


def log_rows(ctxs: Sequence, **cols) -> None:
    """One log row per member; tensors of shape (M,) are split across members (one host copy)."""
    host = {k: (v.tolist() if isinstance(v, torch.Tensor) else v) for k, v in cols.items()}
    for m, ctx in enumerate(ctxs):
        ctx.log(**{k: (v[m] if isinstance(v, list) else v) for k, v in host.items()})


def train_loop(ctxs: Sequence, steps: int, step: Callable[[], dict[str, torch.Tensor]], log_every: int,
               actor: TanhGaussianPolicy | None = None, curve_episodes: int = 0, phase: str = "") -> None:
    """Run ``step`` ``steps`` times: log its (M,) losses every ``log_every`` steps (one host copy per
    row, no per-step sync), and roll out each member's ``actor`` every steps/10 (if ``curve_episodes``)."""
    eval_every = max(1, steps // 10)
    for i in range(steps):
        losses = step()
        if (i + 1) % log_every == 0 or i == steps - 1:
            log_rows(ctxs, step=i + 1, **({"phase": phase} if phase else {}), **losses)
        if curve_episodes and actor is not None and (i + 1) % eval_every == 0:
            for m, ctx in enumerate(ctxs):
                res = ctx.evaluate(MemberPolicy(actor, m), episodes=curve_episodes)
                if res:
                    ctx.log(step=i + 1, **{f"eval_{k}": v for k, v in res.items()})
        if i % 200 == 0:
            ctxs[0].progress(i / steps, f"{phase + ' ' if phase else ''}step {i}/{steps}")
