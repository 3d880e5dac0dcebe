"""Neural layers shared by every continuous-control method: batched MLPs and CNNs, the tanh-Gaussian
policy, CPU copies of one member for evaluation, and the cost network with its file.

Every network carries a leading *member* dimension M: member m is one independent model (a seed,
or one value of ξ_r in a sweep) with its own initialisation and its own data stream, and all M
train in one batched matrix product per layer (``torch.baddbmm``) and one optimiser step. A
member's computation is the same as a lone run with its seed (tests/test_nets.py checks it).
Tensors are laid out (M, B, features).

Networks are initialised on the CPU from the members' generators (:mod:`icrl_bench.sampling`) and
then moved to the training device (:mod:`icrl_bench.training`), so a member starts from the same
weights on any device. Evaluation always runs on the CPU: ``MemberPolicy`` and ``MemberFunction``
hold a CPU copy of one member's weights, taken when they are made.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from icrl_bench.sampling import generators

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # authors' code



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
    """π(a|s): a Gaussian squashed by tanh, scaled to the action bound; log-std clipped to
    [log_std_min, 2] (the authors' −20 unless a method's config raises it, see icrl_bench.algorithms.DRIVING_LOG_STD_MIN)."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, hidden: Sequence[int], gens: Sequence[torch.Generator],
                 act_scale: float = 1.0, log_std_min: float = LOG_STD_MIN):
        super().__init__()
        if not log_std_min < LOG_STD_MAX:
            raise ValueError(f"log_std_min {log_std_min} must be below LOG_STD_MAX {LOG_STD_MAX}")
        self.trunk = MLP(members, obs_dim, hidden, 2 * act_dim, gens)
        self.act_scale, self.log_std_min = act_scale, float(log_std_min)

    def _params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.trunk(obs).float().chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, LOG_STD_MAX)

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


def action_scale(env) -> float:
    """The bound the tanh policy scales its actions to."""
    return float(np.max(np.abs(env.action_space.high)))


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
