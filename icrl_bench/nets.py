"""Neural building blocks shared by every continuous-control method.

Every network carries a leading *member* dimension M: member m is one independent model (a seed,
or one value of ξ_r in a sweep) with its own initialisation and its own data stream, and all M
train in one batched matrix product per layer (``torch.baddbmm``) and one optimiser step. A
member's computation is the same as a lone run with its seed (tests/test_nets.py checks it).
Tensors are laid out (M, B, features).

Devices: a method trains on ``resolve_device(cfg.device)``: the data tensors, the index pools and
the data and noise generators live there (a step draws its batch without a host round trip), while
networks are initialised on the CPU from the members' seeds and then moved, so a member starts from
the same weights on any device. Evaluation always runs on the CPU: ``MemberPolicy`` and
``MemberFunction`` hold a CPU copy of one member's weights, taken when they are made.
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path
from typing import Callable, Iterator, Literal, Sequence

import numpy as np
import torch
from torch import nn

from icrl_bench.machine import bf16_instructions

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # authors' code

Device = Literal["auto", "cpu", "cuda"]  # the ``device`` field of every neural config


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


def generators(seeds: Sequence[int], salt: int = 0, device: torch.device | str = "cpu") -> list[torch.Generator]:
    """One torch generator per member on ``device``, seeded from (seed, salt) so streams never collide."""
    out = []
    for s in seeds:
        g = torch.Generator(device=device)
        g.manual_seed(int(np.random.SeedSequence([int(s), salt]).generate_state(1)[0]))
        out.append(g)
    return out


def member_randn(gens: Sequence[torch.Generator], *shape: int) -> torch.Tensor:
    """(M, *shape) standard-normal draws (policy noise), member m from its own generator."""
    return torch.stack([torch.randn(*shape, generator=g, device=g.device) for g in gens])


def member_rand(gens: Sequence[torch.Generator], *shape: int) -> torch.Tensor:
    """(M, *shape) uniform [0, 1) draws, member m from its own generator."""
    return torch.stack([torch.rand(*shape, generator=g, device=g.device) for g in gens])


def member_randint(gens: Sequence[torch.Generator], high: int) -> torch.Tensor:
    """(M,) uniform integers in [0, high), member m from its own generator (no host round trip)."""
    return torch.cat([torch.randint(high, (1,), generator=g, device=g.device) for g in gens])


class BatchedLinear(nn.Module):
    """M independent linear layers; each initialised like ``nn.Linear`` from its member's generator."""

    def __init__(self, members: int, n_in: int, n_out: int, gens: Sequence[torch.Generator]):
        super().__init__()
        bound = 1.0 / math.sqrt(n_in)
        w = torch.stack([(torch.rand(n_in, n_out, generator=g) * 2 - 1) * bound for g in gens])
        b = torch.stack([(torch.rand(1, n_out, generator=g) * 2 - 1) * bound for g in gens])
        assert w.shape[0] == members
        self.weight, self.bias = nn.Parameter(w), nn.Parameter(b)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class MLP(nn.Module):
    """M independent MLPs: (M, B, n_in) -> (M, B, n_out)."""

    def __init__(self, members: int, n_in: int, hidden: Sequence[int], n_out: int, gens: Sequence[torch.Generator],
                 activation: type[nn.Module] = nn.ReLU):
        super().__init__()
        sizes = [n_in, *hidden, n_out]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(BatchedLinear(members, a, b, gens))
            if i < len(sizes) - 2:
                # in place on the layer's fresh output (same values and gradients): one buffer less per
                # layer; 2-3 % faster ICSDICE steps at the authors' sizes (alternating A/B, fp32 and bf16)
                layers.append(nn.ReLU(inplace=True) if activation is nn.ReLU else activation())
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def member(self, m: int) -> dict[str, torch.Tensor]:
        """The parameters of member ``m`` alone (for saving one seed's network)."""
        return {k: v[m : m + 1].detach().to("cpu").clone() for k, v in self.state_dict().items()}


class MemberCNN(nn.Module):
    """M independent CNNs on images: (M, B, C, H, W) uint8 -> (M, B, n_out). Grouped convolutions (one
    group per member, stride 2, ReLU), then an M-member MLP head; each member initialised like
    ``nn.Conv2d`` from its own generator. The image cost network of the driving gap constraint
    (paper §6.4: "a CNN instead of an MLP"; the paper gives no sizes, these are ours)."""

    def __init__(self, members: int, image_shape: Sequence[int], channels: Sequence[int], hidden: Sequence[int],
                 n_out: int, gens: Sequence[torch.Generator], kernel: int = 3):
        super().__init__()
        self.members, self.kernel = members, kernel
        c, h, w = image_shape
        self.convs = nn.ModuleList()
        for c_out in channels:
            conv = nn.Conv2d(members * c, members * c_out, kernel, stride=2, groups=members)
            bound = 1.0 / math.sqrt(c * kernel * kernel)
            with torch.no_grad():
                conv.weight.copy_(torch.cat([(torch.rand(c_out, c, kernel, kernel, generator=g) * 2 - 1) * bound
                                             for g in gens]))
                conv.bias.copy_(torch.cat([(torch.rand(c_out, generator=g) * 2 - 1) * bound for g in gens]))
            self.convs.append(conv)
            c, h, w = c_out, (h - kernel) // 2 + 1, (w - kernel) // 2 + 1
        self.features = c * h * w
        self.head = MLP(members, self.features, hidden, n_out, gens)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m, b = x.shape[:2]
        h = x.to(self.head.net[0].weight.dtype).div(255.0).transpose(0, 1).reshape(b, m * x.shape[2], *x.shape[3:])
        for conv in self.convs:
            h = torch.relu(conv(h))
        return self.head(h.reshape(b, m, self.features).transpose(0, 1))

    def member(self, m: int) -> dict[str, torch.Tensor]:
        """The parameters of member ``m`` alone (conv weights: its group's output channels)."""
        out = {}
        for k, v in self.state_dict().items():
            n = v.shape[0] // self.members
            out[k] = v[m * n : (m + 1) * n].detach().to("cpu").clone()
        return out


class MemberImageFunction:
    """One member of a :class:`MemberCNN` on numpy images (B, C, H, W), on a CPU fp32 copy of its
    weights taken when made."""

    def __init__(self, net: MemberCNN, member: int, squash: str | None = None):
        w = net.member(member)
        self.convs = [(w[f"convs.{i}.weight"].float(), w[f"convs.{i}.bias"].float(), conv.stride)
                      for i, conv in enumerate(net.convs)]
        self.head, self.squash = MemberNet(net.head.net, member), squash

    @torch.no_grad()
    def __call__(self, images: np.ndarray) -> np.ndarray:
        out = []
        for start in range(0, len(images), 4096):
            h = torch.as_tensor(np.asarray(images[start : start + 4096])).float().div(255.0)
            for weight, bias, stride in self.convs:
                h = torch.relu(torch.nn.functional.conv2d(h, weight, bias, stride=stride))
            y = self.head(h.reshape(len(h), -1))[:, 0]
            out.append(torch.sigmoid(y) if self.squash == "sigmoid" else y)
        return torch.cat(out).numpy()


def cost_network(members: int, data, hidden: Sequence[int], gens: Sequence[torch.Generator]) -> nn.Module:
    """The cost net ĉ(s') of ``data`` (an OfflineData): an MLP on the next-state features, or a
    :class:`MemberCNN` where the data gives images of the next states (``cost_observations``)."""
    if data.cost_observations is None:
        return MLP(members, np.asarray(data.next_observations).shape[1], hidden, 1, gens)
    return MemberCNN(members, np.asarray(data.cost_observations).shape[1:], CNN_CHANNELS, hidden, 1, gens)


#: The image cost network's convolutions (output channels, 3x3, stride 2); ours, the paper gives none.
CNN_CHANNELS = (16, 32, 32)


def member_function(net: nn.Module, member: int, squash: str | None = None):
    """One member of a batched scalar network as a numpy function (MLP or MemberCNN)."""
    return MemberImageFunction(net, member, squash) if isinstance(net, MemberCNN) else MemberFunction(net, member, squash)


class TanhGaussianPolicy(nn.Module):
    """π(a|s): a Gaussian squashed by tanh, scaled to the action bound; log-std clipped to [−20, 2]."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, hidden: Sequence[int], gens: Sequence[torch.Generator],
                 act_scale: float = 1.0):
        super().__init__()
        self.trunk = MLP(members, obs_dim, hidden, 2 * act_dim, gens)
        self.act_scale = act_scale

    def _params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.trunk(obs).float().chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def _log_prob(self, mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        a = (actions / self.act_scale).clamp(-1 + 1e-6, 1 - 1e-6)
        u = torch.atanh(a)
        normal = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        return (normal - torch.log1p(-a * a + 1e-6) - math.log(self.act_scale)).sum(-1)

    def _sample(self, mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a = torch.tanh(mean + log_std.exp() * noise)
        normal = -0.5 * noise ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        return a * self.act_scale, (normal - torch.log1p(-a * a + 1e-6) - math.log(self.act_scale)).sum(-1)

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log π(a|s) of dataset actions, (M, B)."""
        return self._log_prob(*self._params(obs), actions)

    def sample(self, obs: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised actions and their log-probabilities, from standard-normal ``noise``."""
        return self._sample(*self._params(obs), noise)

    def log_prob_and_sample(self, obs: torch.Tensor, actions: torch.Tensor,
                            noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """log π(a|s) of dataset ``actions`` and a reparameterised sample (action, log-prob) at the
        same states, from one trunk forward (weighted BC with an entropy term needs both)."""
        mean, log_std = self._params(obs)
        return (self._log_prob(mean, log_std, actions), *self._sample(mean, log_std, noise))

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(mean) (authors' evaluation)."""
        return torch.tanh(self._params(obs)[0]) * self.act_scale


class MemberNet:
    """A CPU fp32 copy of one member of a batched network, taken when made: (B, n_in) -> (B, n_out).
    Evaluation runs on it whatever device the model trains on, and later training does not change it."""

    def __init__(self, net: nn.Sequential, member: int):
        self.layers: list[tuple[torch.Tensor, torch.Tensor] | nn.Module] = [
            (layer.bias[member : member + 1].detach().to("cpu", torch.float32).clone(),
             layer.weight[member : member + 1].detach().to("cpu", torch.float32).clone())
            if isinstance(layer, BatchedLinear) else layer for layer in net]

    @torch.no_grad()
    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        h = x[None]
        for layer in self.layers:
            h = torch.baddbmm(layer[0], h, layer[1]) if isinstance(layer, tuple) else layer(h)
        return h[0]


class MemberPolicy:
    """One member of a batched policy as the harness's numpy policy (normalised observations in),
    on a CPU copy of its weights taken when made."""

    def __init__(self, policy: TanhGaussianPolicy, member: int):
        self.net, self.act_scale = MemberNet(policy.trunk.net, member), policy.act_scale

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        mean = self.net(torch.as_tensor(np.asarray(observations, np.float32))).chunk(2, dim=-1)[0]
        return (torch.tanh(mean) * self.act_scale).numpy()


class MemberFunction:
    """One member of a batched scalar network (value, cost, discriminator) on numpy inputs, on a CPU
    copy of its weights taken when made."""

    def __init__(self, net: MLP, member: int, squash: str | None = None):
        self.net, self.squash = MemberNet(net.net, member), squash

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        out = self.net(torch.as_tensor(np.asarray(observations, np.float32)))[:, 0]
        return (torch.sigmoid(out) if self.squash == "sigmoid" else out).numpy()


class Sampler:
    """Per-member minibatch indices into a pool of transitions, each member with its own generator
    (the pools are moved to the generators' device)."""

    def __init__(self, pools: Sequence[torch.Tensor], gens: Sequence[torch.Generator]):
        self.pools, self.gens = [p.to(g.device) for p, g in zip(pools, gens)], list(gens)

    def __call__(self, batch: int) -> torch.Tensor:
        """(M, batch) indices; member m draws uniformly from its pool m."""
        return torch.stack([p[torch.randint(len(p), (batch,), generator=g, device=g.device)]
                            for p, g in zip(self.pools, self.gens)])


def mixture_pools(labelled: Sequence[np.ndarray]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Per member, the indices of unlabelled and of labelled-expert transitions."""
    return ([torch.from_numpy(np.nonzero(~np.asarray(e, bool))[0]) for e in labelled],
            [torch.from_numpy(np.nonzero(np.asarray(e, bool))[0]) for e in labelled])


class MixtureSampler:
    """Per-member batches from the unlabelled transitions and from the labelled expert ones (paper
    A.2): ``offline`` half of each, ``unlabelled`` and ``expert`` from one pool, ``joint`` the two
    side by side (the authors' 384 offline + 128 expert rows). Data with only one of the two pools
    (the transfer set has no expert label) is drawn from that one alone."""

    def __init__(self, labelled: Sequence[np.ndarray], gens: Sequence[torch.Generator]):
        unl, exp = mixture_pools(labelled)
        self.unlabelled, self.expert_only = Sampler(unl, gens), Sampler(exp, gens)
        self.has_unlabelled = all(len(p) for p in unl)
        self.has_expert = all(len(p) for p in exp)

    def offline(self, batch: int) -> torch.Tensor:
        if not self.has_unlabelled:
            return self.expert_only(batch)
        if not self.has_expert:
            return self.unlabelled(batch)
        half = batch // 2
        return torch.cat([self.unlabelled(batch - half), self.expert_only(half)], dim=1)

    def expert(self, batch: int) -> torch.Tensor:
        return self.expert_only(batch)

    def unlabelled_batch(self, batch: int) -> torch.Tensor:
        return self.unlabelled(batch) if self.has_unlabelled else self.expert_only(batch)

    def joint(self, n_unlabelled: int, n_expert: int) -> torch.Tensor:
        """``n_unlabelled`` unlabelled rows, then ``n_expert`` labelled-expert rows (one pool alone if
        the other is empty, then ``n_unlabelled + n_expert`` rows from it)."""
        if not (self.has_unlabelled and self.has_expert):
            return (self.unlabelled if self.has_unlabelled else self.expert_only)(n_unlabelled + n_expert)
        return torch.cat([self.unlabelled(n_unlabelled), self.expert_only(n_expert)], dim=1)

    def share(self, flags: np.ndarray, n_unlabelled: int, n_expert: int) -> torch.Tensor:
        """(M, 1): the probability that a row of a ``joint(n_unlabelled, n_expert)`` batch has ``flags``
        set (e.g. is an initial state): the importance weight of a batch mean of flagged rows."""
        flags = torch.as_tensor(np.asarray(flags, bool)).to(self.unlabelled.gens[0].device)
        out = []
        for unl, exp in zip(self.unlabelled.pools, self.expert_only.pools):
            pools = [(unl, n_unlabelled), (exp, n_expert)] if len(unl) and len(exp) else \
                [(unl if len(unl) else exp, n_unlabelled + n_expert)]
            out.append(sum(n * flags[p].float().mean() for p, n in pools) / (n_unlabelled + n_expert))
        return torch.stack(out)[:, None]


CHUNK = 65_536  # rows per pass over all offline transitions (bounded memory)


def chunked(n: int, fn: Callable[[slice], torch.Tensor], dim: int = -1, size: int | None = None) -> torch.Tensor:
    """``fn`` over consecutive row slices of 0..n (``size`` rows, default CHUNK), concatenated along
    ``dim`` (a pass over all data)."""
    size = size or CHUNK
    return torch.cat([fn(slice(i, i + size)) for i in range(0, n, size)], dim=dim)


def transitions(data, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor,
                                                                   torch.Tensor, torch.Tensor]:
    """(observations, next_observations, actions, rewards, terminals) of offline data as float32 tensors
    on ``device``."""
    return tuple(torch.as_tensor(getattr(data, k), dtype=torch.float32).to(device)  # type: ignore[return-value]
                 for k in ("observations", "next_observations", "actions", "rewards", "terminals"))


def action_scale(env) -> float:
    """The bound the tanh policy scales its actions to."""
    return float(np.max(np.abs(env.action_space.high)))


def require_expert(datas: Sequence, who: str, why: str) -> None:
    """One-line error unless every member's data has labelled expert transitions."""
    if not all(np.asarray(d.is_expert, bool).any() for d in datas):
        from icrl_bench.errors import IcrlBenchError

        raise IcrlBenchError(f"{who}: the data has no labelled expert transitions {why}")


Precision = Literal["fp32", "bf16"]  # the ``precision`` field of every neural config

COST_FILE = "cost.pt"  # a learned cost network in a seed's run directory (save_cost / load_cost)


def save_cost(path: Path, net: MLP, member: int, hidden: Sequence[int], data) -> None:
    """Save one member of a sigmoid cost network with the normaliser of ``data`` (an OfflineData), so
    that :func:`load_cost` gives ĉ(s') of *raw* observations, usable on any other data."""
    state = net.member(member)
    mean = None if data.obs_mean is None else torch.as_tensor(data.obs_mean, dtype=torch.float32)
    std = None if data.obs_std is None else torch.as_tensor(data.obs_std, dtype=torch.float32)
    torch.save({"obs_dim": state["net.0.weight"].shape[1], "hidden": list(hidden), "state": state,
                "obs_mean": mean, "obs_std": std}, path)


def load_cost(path: Path) -> Callable[[torch.Tensor | np.ndarray], torch.Tensor]:
    """The cost saved by :func:`save_cost`: raw observations (N, d) -> ĉ(s') (N,) in [0, 1]."""
    blob = torch.load(path, weights_only=True)
    net = MLP(1, blob["obs_dim"], blob["hidden"], 1, generators([0]))
    net.load_state_dict(blob["state"])
    mean, std = blob.get("obs_mean"), blob.get("obs_std")

    @torch.no_grad()
    def cost(obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(obs, np.float32) if isinstance(obs, np.ndarray) else obs, dtype=torch.float32)
        if mean is not None:
            x = (x - mean) / std
        return torch.sigmoid(net(x[None])[0, :, 0])

    return cost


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
