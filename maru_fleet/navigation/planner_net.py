"""The Planner's torch actors for training, with a TanhNormal head.

``PlannerNet`` is the published tanh MLP h-2h-h; ``PairwisePlannerNet`` scores every neighbour
with one shared network (see ``planner``). Mean from the network, a state-independent log-std
parameter; actions live in [-1, 1]^(2M). ``to_planner`` exports the same weights to the numpy
``Planner`` used for inference.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from maru_fleet.navigation.planner import (
    HIDDEN_GAIN,
    NEIGHBOUR_FEATURES,
    OUTPUT_GAIN,
    PAD_DISTANCE,
    PAIRWISE_EMBED_LAYERS,
    PAIRWISE_HIDDEN,
    SELF_FEATURES,
    Planner,
    hidden_size,
    layer_sizes,
    observation_size,
)

_LOG_2 = math.log(2.0)


class TanhNormal:
    """Normal(loc, scale) squashed by tanh; densities over the last dim include the Jacobian.

    log p(a) = log N(x) - sum log(1 - tanh(x)^2), with x = atanh(a), where
    log(1 - tanh(x)^2) = 2 (log 2 - x - softplus(-2x)) stays finite for |a| -> 1.
    """

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, eps: float | None = None) -> None:
        self.loc = loc
        self.scale = scale
        self.base = torch.distributions.Normal(loc, scale)
        self.eps = eps if eps is not None else float(torch.finfo(loc.dtype).eps)

    @staticmethod
    def _log_jacobian(x: torch.Tensor) -> torch.Tensor:
        return 2.0 * (_LOG_2 - x - F.softplus(-2.0 * x))

    def log_prob_pre_tanh(self, x: torch.Tensor) -> torch.Tensor:
        """log p(tanh(x)) summed over the last dim, from the pre-tanh value (what PPO stores)."""
        return (self.base.log_prob(x) - self._log_jacobian(x)).sum(-1)

    def sample_pre_tanh(self) -> tuple[torch.Tensor, torch.Tensor]:
        """A pre-tanh sample x (the action is tanh(x)) and its exact log-prob: PPO stores x, so
        no atanh of a saturated action is ever needed."""
        with torch.no_grad():
            x = self.base.sample()
            return x, self.log_prob_pre_tanh(x)

    def log_prob(self, action: torch.Tensor) -> torch.Tensor:
        """log p(action) summed over the last dim; actions at +-1 are clamped inside by eps."""
        limit = 1.0 - self.eps
        x = torch.atanh(action.clamp(-limit, limit))
        return self.log_prob_pre_tanh(x)

    def entropy(self, n_samples: int = 1) -> torch.Tensor:
        """Monte Carlo entropy estimate per row (differentiable, reparameterised)."""
        x = self.base.rsample((n_samples,))
        return -self.log_prob_pre_tanh(x).mean(0)

    @property
    def mode(self) -> torch.Tensor:
        """The deterministic action: tanh of the mean (what the numpy Planner outputs)."""
        return torch.tanh(self.loc)


class PlannerNet(nn.Module):
    """Actor: obs (B, 5 + 7M) -> TanhNormal over 2M outputs (targets, then alpha logits)."""

    arch = "mlp"

    def __init__(
        self, obs_size: int, n_outputs: int, hidden: int, log_std_init: float = 0.0
    ) -> None:
        super().__init__()
        self.hidden = hidden
        self.mlp = nn.Sequential(
            nn.Linear(obs_size, hidden),
            nn.Tanh(),
            nn.Linear(hidden, 2 * hidden),
            nn.Tanh(),
            nn.Linear(2 * hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, n_outputs),
        )
        self.log_std = nn.Parameter(torch.full((n_outputs,), float(log_std_init)))
        linears = [m for m in self.mlp if isinstance(m, nn.Linear)]
        for i, layer in enumerate(linears):
            nn.init.orthogonal_(layer.weight, OUTPUT_GAIN if i == len(linears) - 1 else HIDDEN_GAIN)
            nn.init.zeros_(layer.bias)

    @classmethod
    def for_setting(cls, n_agents: int, log_std_init: float = 0.0) -> PlannerNet:
        m = n_agents - 1
        return cls(observation_size(m), 2 * m, hidden_size(n_agents), log_std_init)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Pre-tanh mean (B, 2M)."""
        return self.mlp(obs)

    def mean_parameters(self) -> list[nn.Parameter]:
        """The parameters of the mean (what a regression onto a prior fits; not the log-std)."""
        return list(self.mlp.parameters())

    def distribution(self, obs: torch.Tensor) -> TanhNormal:
        loc = self.mlp(obs)
        return TanhNormal(loc, self.log_std.exp().expand_as(loc))

    def to_planner(self, trained: bool, metadata: dict[str, Any]) -> Planner:
        """The numpy inference Planner with these weights."""
        linears = [m for m in self.mlp if isinstance(m, nn.Linear)]
        weights = [layer.weight.detach().double().numpy().T.copy() for layer in linears]
        biases = [layer.bias.detach().double().numpy().copy() for layer in linears]
        meta = {"hidden": self.hidden, **metadata, "arch": self.arch}
        return Planner(weights, biases, self.log_std.detach().double().numpy(), meta, trained)

    @classmethod
    def from_planner(cls, planner: Planner) -> PlannerNet:
        """A torch actor initialised from a numpy Planner (e.g. to continue training)."""
        net = cls(planner.weights[0].shape[0], planner.weights[-1].shape[1], planner.weights[0].shape[1])
        linears = [m for m in net.mlp if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for layer, w, b in zip(linears, planner.weights, planner.biases):
                layer.weight.copy_(torch.as_tensor(w.T))
                layer.bias.copy_(torch.as_tensor(b))
            net.log_std.copy_(torch.as_tensor(planner.log_std))
        return net


def _layers(sizes: list[tuple[int, int]]) -> list[nn.Linear]:
    layers = [nn.Linear(i, o) for i, o in sizes]
    for k, layer in enumerate(layers):
        nn.init.orthogonal_(layer.weight, OUTPUT_GAIN if k == len(layers) - 1 else HIDDEN_GAIN)
        nn.init.zeros_(layer.bias)
    return layers


class PairwisePlannerNet(nn.Module):
    """Actor scoring each neighbour alike: (ego, neighbour, mean embedding) -> (target, alpha logit).

    Two log-stds, one for targets and one for alphas, shared by every neighbour slot, so the same
    weights act for any number of neighbours.
    """

    arch = "pairwise"

    def __init__(self, log_std_init: float = 0.0) -> None:
        super().__init__()
        self.hidden = PAIRWISE_HIDDEN
        layers = _layers(layer_sizes("pairwise", 2))
        k = PAIRWISE_EMBED_LAYERS
        self.embed = nn.Sequential(*[m for layer in layers[:k] for m in (layer, nn.Tanh())])
        self.score = nn.Sequential(*[m for layer in layers[k:-1] for m in (layer, nn.Tanh())], layers[-1])
        self.log_std = nn.Parameter(torch.full((2,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Pre-tanh mean (B, 2M): targets of every neighbour slot, then their alpha logits."""
        b = obs.shape[0]
        m = (obs.shape[1] - SELF_FEATURES) // NEIGHBOUR_FEATURES
        nb = obs[:, SELF_FEATURES:].reshape(b, m, NEIGHBOUR_FEATURES)
        x = self.embed(torch.cat([obs[:, None, :SELF_FEATURES].expand(b, m, SELF_FEATURES), nb], dim=-1))
        real = (nb[..., 5] < PAD_DISTANCE / 2).to(x.dtype)[..., None]
        context = (x * real).sum(1) / real.sum(1).clamp(min=1.0)
        out = self.score(torch.cat([x, context[:, None].expand_as(x)], dim=-1))
        return torch.cat([out[..., 0], out[..., 1]], dim=-1)

    def mean_parameters(self) -> list[nn.Parameter]:
        return list(self.embed.parameters()) + list(self.score.parameters())

    def _linears(self) -> list[nn.Linear]:
        return [m for m in (*self.embed, *self.score) if isinstance(m, nn.Linear)]

    def distribution(self, obs: torch.Tensor) -> TanhNormal:
        loc = self.forward(obs)
        m = loc.shape[-1] // 2
        return TanhNormal(loc, self.log_std.exp().repeat_interleave(m).expand_as(loc))

    def to_planner(self, trained: bool, metadata: dict[str, Any]) -> Planner:
        weights = [layer.weight.detach().double().numpy().T.copy() for layer in self._linears()]
        biases = [layer.bias.detach().double().numpy().copy() for layer in self._linears()]
        meta = {"hidden": self.hidden, **metadata, "arch": self.arch}
        return Planner(weights, biases, self.log_std.detach().double().numpy(), meta, trained)

    @classmethod
    def from_planner(cls, planner: Planner) -> PairwisePlannerNet:
        net = cls()
        with torch.no_grad():
            for layer, w, b in zip(net._linears(), planner.weights, planner.biases):
                layer.weight.copy_(torch.as_tensor(w.T))
                layer.bias.copy_(torch.as_tensor(b))
            net.log_std.copy_(torch.as_tensor(planner.log_std))
        return net


def actor_for(arch: str, n_agents: int, log_std_init: float = 0.0) -> PlannerNet | PairwisePlannerNet:
    """A fresh torch actor of this architecture for N agents."""
    layer_sizes(arch, n_agents)  # unknown architectures fail here, with the choices
    if arch == "pairwise":
        return PairwisePlannerNet(log_std_init)
    return PlannerNet.for_setting(n_agents, log_std_init)


def actor_from_planner(planner: Planner) -> PlannerNet | PairwisePlannerNet:
    """The torch actor holding a numpy Planner's weights (e.g. to continue training)."""
    return PairwisePlannerNet.from_planner(planner) if planner.arch == "pairwise" else PlannerNet.from_planner(planner)
