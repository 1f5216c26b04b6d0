"""The Planner's torch actor for training: tanh MLP h-2h-h with a TanhNormal head.

Mean from the MLP, a state-independent log-std parameter; actions live in [-1, 1]^(2M).
``to_planner`` exports the same weights to the numpy ``Planner`` used for inference.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from maru_fleet.navigation.planner import (
    HIDDEN_GAIN,
    OUTPUT_GAIN,
    Planner,
    hidden_size,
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

    def _log_prob_pre_tanh(self, x: torch.Tensor) -> torch.Tensor:
        return (self.base.log_prob(x) - self._log_jacobian(x)).sum(-1)

    def rsample(self) -> torch.Tensor:
        """Reparameterised sample (gradients flow to loc and scale)."""
        return torch.tanh(self.base.rsample())

    def sample(self) -> torch.Tensor:
        with torch.no_grad():
            return self.rsample()

    def sample_with_log_prob(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample and its log-prob computed from the pre-tanh value (exact, no atanh)."""
        with torch.no_grad():
            x = self.base.sample()
            return torch.tanh(x), self._log_prob_pre_tanh(x)

    def log_prob(self, action: torch.Tensor) -> torch.Tensor:
        """log p(action) summed over the last dim; actions at +-1 are clamped inside by eps."""
        limit = 1.0 - self.eps
        x = torch.atanh(action.clamp(-limit, limit))
        return self._log_prob_pre_tanh(x)

    def entropy(self, n_samples: int = 1) -> torch.Tensor:
        """Monte Carlo entropy estimate per row (differentiable, reparameterised)."""
        x = self.base.rsample((n_samples,))
        return -self._log_prob_pre_tanh(x).mean(0)

    @property
    def mode(self) -> torch.Tensor:
        """The deterministic action: tanh of the mean (what the numpy Planner outputs)."""
        return torch.tanh(self.loc)


class PlannerNet(nn.Module):
    """Actor: obs (B, 5 + 7M) -> TanhNormal over 2M outputs (targets, then alpha logits)."""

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

    def distribution(self, obs: torch.Tensor) -> TanhNormal:
        loc = self.mlp(obs)
        return TanhNormal(loc, self.log_std.exp().expand_as(loc))

    def to_planner(self, trained: bool, metadata: dict[str, Any]) -> Planner:
        """The numpy inference Planner with these weights."""
        linears = [m for m in self.mlp if isinstance(m, nn.Linear)]
        weights = [layer.weight.detach().double().numpy().T.copy() for layer in linears]
        biases = [layer.bias.detach().double().numpy().copy() for layer in linears]
        meta = {"hidden": self.hidden, **metadata}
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
