"""Stateless soft actor-critic: the paper's input selector (Section III, Algorithm 1).

The paper frames input selection as an infinite-armed bandit: no state, no transitions, discount
``gamma = 0``. So the "Q-function" is a regression of the observed reward ``r(a) = -|f_hat(a)|``
(eq. 11) on the action, and the actor is one Gaussian over the normalized input box, squashed by
``tanh`` into ``(-1, 1)^dim``. Everything here works in that unit box; the trainer maps to physical
units at its edges.

Reads top to bottom: the hyper-parameters, the squashed-Gaussian density, and the learner
(`StatelessSAC`: sample -> observe -> critic steps -> actor and temperature steps). Its critic
leaves as plain arrays (`StatelessSAC.export_critic`), which `mavguard.model.CriticParams` loads
and evaluates for the model file and the daemon. Algorithm 1 around it: `training.algorithm1`.

Conventions follow CleanRL's ``sac_continuous_action.py`` and Stable-Baselines3 where the paper is
silent: twin critics with the minimum in the actor loss, log-std squashed into [-5, 2], a learned
temperature tuned to the target entropy ``-dim``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

torch.set_num_threads(1)  # see the package docstring: one intra-op thread per process

_DTYPE = torch.float64  # float64 so that torch and the numpy export agree to ~1e-15
_BOX_MARGIN = 1e-9  # samples whose tanh rounds to +-1 are kept this far inside (-1, 1)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclass(frozen=True)
class SACConfig:
    """Hyper-parameters of `StatelessSAC`; validated on construction."""

    hidden_sizes: tuple[int, ...] = (64, 64)
    """Widths of the critic MLP's hidden layers (ReLU); samples are few, so keep it small."""
    twin_critics: bool = True
    """Train two critics and use their minimum (clipped double Q) for the actor and predictions."""
    full_covariance: bool = True
    """Actor covariance as a full Cholesky factor (True) or diagonal (False)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor's mean and Cholesky factor."""
    critic_lr: float = 1e-3
    """Adam(W) learning rate of the critic(s)."""
    alpha_lr: float = 1e-3
    """Adam learning rate of log(alpha), the entropy temperature."""
    critic_weight_decay: float = 0.0
    """Decoupled (AdamW) weight decay of the critic(s); 0 is plain Adam."""
    initial_alpha: float = 1.0
    """Entropy temperature at the start (alpha = 1 is the paper's eq. 5)."""
    autotune_alpha: bool = True
    """Learn alpha towards the target entropy (SAC); False keeps it at initial_alpha."""
    target_entropy: float | None = None
    """Target entropy of the squashed policy in nats; None means -dim (SAC's default)."""
    log_std_min: float = -5.0
    """Lower bound of the log of each Cholesky diagonal entry (pre-tanh space)."""
    log_std_max: float = 2.0
    """Upper bound of the log of each Cholesky diagonal entry (pre-tanh space)."""
    initial_log_std: float = 0.0
    """Initial log std of every pre-tanh coordinate (0: tanh(N(0, 1)) covers the box)."""
    steps_per_sample: int = 20
    """Critic gradient steps taken by `observe` per new sample (samples are dear, steps cheap)."""
    critic_steps_per_actor_step: int = 1
    """Critic steps per actor-and-temperature step (CleanRL's policy_frequency, no catch-up)."""
    batch_size: int = 512
    """Critic minibatch; the full stored set is used while it holds no more samples than this."""
    actor_batch_size: int = 256
    """Reparameterized policy samples per actor step (Monte Carlo size of eq. 7)."""
    min_reward_std: float = 1e-6
    """Floor of the reward scale used to normalize the critic's targets."""
    torch_threads: int | None = 1
    """torch intra-op threads inside this class's calls, restored on return; None: leave as is."""

    def __post_init__(self) -> None:
        if isinstance(self.hidden_sizes, list):
            object.__setattr__(self, "hidden_sizes", tuple(self.hidden_sizes))

        def require(name: str, ok, allowed: str) -> None:
            value = getattr(self, name)
            if not ok(value):
                raise ValueError(f"SACConfig.{name} = {value!r}: must be {allowed}")

        require("hidden_sizes", lambda v: isinstance(v, tuple) and len(v) > 0
                and all(_is_int(h) and h >= 1 for h in v), "a non-empty tuple of ints >= 1")
        for name in ("twin_critics", "full_covariance", "autotune_alpha"):
            require(name, lambda v: isinstance(v, bool), "a bool")
        for name in ("actor_lr", "critic_lr", "alpha_lr", "initial_alpha", "min_reward_std"):
            require(name, lambda v: _is_real(v) and v > 0, "a finite float > 0")
        require("critic_weight_decay", lambda v: _is_real(v) and v >= 0, "a finite float >= 0")
        require("target_entropy", lambda v: v is None or _is_real(v), "None or a finite float")
        require("log_std_max", _is_real, "a finite float")
        require("log_std_min", lambda v: _is_real(v) and v < self.log_std_max,
                f"a finite float < log_std_max = {self.log_std_max}")
        require("initial_log_std",
                lambda v: _is_real(v) and self.log_std_min < v < self.log_std_max,
                f"a float in the open interval ({self.log_std_min}, {self.log_std_max})")
        for name in ("steps_per_sample", "critic_steps_per_actor_step", "batch_size",
                     "actor_batch_size"):
            require(name, lambda v: _is_int(v) and v >= 1, "an int >= 1")
        require("torch_threads", lambda v: v is None or (_is_int(v) and v >= 1),
                "None or an int >= 1")


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    """A finite int or float (not a bool)."""
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and math.isfinite(value)
    )


@contextmanager
def _torch_threads(n: int | None) -> Iterator[None]:
    """Run torch with ``n`` intra-op threads and restore the caller's setting afterwards.

    The tensors here are tiny: a second thread does not help, and on a loaded machine (the
    trainer runs simulations beside us) OpenMP threads waiting for a core cost up to 10x.
    Process-global while active: do not train two instances from two threads at once.
    """
    before = torch.get_num_threads()
    if n is None or n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# --- the squashed Gaussian: a = tanh(u), u ~ N(mu, L L^T) ----------------------------------------


def _log1m_tanh2(u: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2), stable for any u (the tanh log-determinant, per coordinate)."""
    return 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))


def _squashed_log_prob(z: torch.Tensor, u: torch.Tensor, log_diag: torch.Tensor) -> torch.Tensor:
    """log pi(a) for a = tanh(u), u = mu + L z: Gaussian log density minus the tanh Jacobian."""
    gaussian = (-0.5 * z**2 - _LOG_SQRT_2PI).sum(-1) - log_diag.sum()
    return gaussian - _log1m_tanh2(u).sum(-1)


class _Critics(nn.Module):
    """``k`` independent ReLU MLPs ``R^dim -> R``, one batched matmul per layer for all of them.

    Layer ``l`` holds ``weights[l]`` of shape (k, out, in) and ``biases[l]`` of shape (k, 1, out):
    critic ``j`` is Linear -> ReLU -> ... -> Linear, ``W = weights[l][j]``, ``b = biases[l][j, 0]``.
    """

    def __init__(self, k: int, dim: int, hidden: tuple[int, ...], generator: torch.Generator):
        super().__init__()
        sizes = (dim, *hidden, 1)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()

        def uniform(bound: float, *shape: int) -> nn.Parameter:
            u01 = torch.rand(*shape, generator=generator, dtype=_DTYPE)
            return nn.Parameter((2.0 * u01 - 1.0) * bound)

        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(fan_in)  # torch.nn.Linear's default init, from our generator
            self.weights.append(uniform(bound, k, fan_out, fan_in))
            self.biases.append(uniform(bound, k, 1, fan_out))
        with torch.no_grad():  # before any data the critics predict the reward mean exactly
            self.weights[-1].zero_()
            self.biases[-1].zero_()

    def forward(self, a: torch.Tensor) -> torch.Tensor:
        """Normalized outputs of every critic, shape (k, n), for inputs ``a`` of shape (n, dim)."""
        h = a.expand(self.weights[0].shape[0], *a.shape)
        for layer, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(bias, h, weight.transpose(1, 2))
            if layer < len(self.weights) - 1:
                h = torch.relu(h)
        return h.squeeze(-1)


class StatelessSAC:
    """Soft actor-critic for the paper's stateless bandit over the unit box ``(-1, 1)^dim``.

    Actor: ``a = tanh(u)``, ``u ~ N(mu, L L^T)`` with free parameters ``mu`` and a lower-triangular
    Cholesky factor ``L`` (diagonal only when ``config.full_covariance`` is False); the log of each
    diagonal entry of ``L`` is squashed into ``[log_std_min, log_std_max]`` as in CleanRL.
    Critic(s): ReLU MLPs ``Q_k(a)`` regressing the normalized observed reward.
    Every call that draws randomness uses one internal ``torch.Generator`` seeded with ``seed``, so
    the same seed and call sequence give bit-identical results on CPU; torch's global RNG is left
    as it was.
    """

    def __init__(self, dim: int, config: SACConfig = SACConfig(), seed: int = 0) -> None:
        if not _is_int(dim) or dim < 1:
            raise ValueError(f"dim = {dim!r}: must be an int >= 1")
        if not isinstance(config, SACConfig):
            raise ValueError(f"config must be a SACConfig, got {type(config).__name__}")
        if not _is_int(seed) or not 0 <= seed < 2**63:
            raise ValueError(f"seed = {seed!r}: must be an int in [0, 2**63)")
        self.dim = int(dim)
        self.config = config
        self.seed = int(seed)
        c = config

        # Seeding at the top: one generator for the critics' init and all sampling; torch's
        # global RNG is never touched.
        self._gen = torch.Generator().manual_seed(self.seed)
        self._critics = _Critics(2 if c.twin_critics else 1, self.dim, c.hidden_sizes, self._gen)
        self._critic_params = list(self._critics.parameters())

        # Actor: free parameters, no state input.
        span = c.log_std_max - c.log_std_min
        raw0 = math.atanh(2.0 * (c.initial_log_std - c.log_std_min) / span - 1.0)
        self._mu = nn.Parameter(torch.zeros(self.dim, dtype=_DTYPE))
        self._log_std_raw = nn.Parameter(torch.full((self.dim,), raw0, dtype=_DTYPE))
        actor_params = [self._mu, self._log_std_raw]
        self._tril_raw: nn.Parameter | None = None
        if c.full_covariance:  # only the strictly lower triangle is used (and gets gradients)
            self._tril_raw = nn.Parameter(torch.zeros(self.dim, self.dim, dtype=_DTYPE))
            actor_params.append(self._tril_raw)
        self._log_alpha = nn.Parameter(torch.tensor(math.log(c.initial_alpha), dtype=_DTYPE))
        self._target_entropy = -float(self.dim) if c.target_entropy is None else c.target_entropy

        self._critic_opt = torch.optim.AdamW(
            self._critic_params, lr=c.critic_lr, weight_decay=c.critic_weight_decay
        )
        # One optimizer, two parameter groups: the actor and log(alpha) step together.
        policy_groups = [{"params": actor_params, "lr": c.actor_lr}]
        if c.autotune_alpha:
            policy_groups.append({"params": [self._log_alpha], "lr": c.alpha_lr})
        self._policy_opt = torch.optim.Adam(policy_groups)

        # Everything seen so far, kept re-scorable (see `relabel`).
        self._x = np.empty((0, self.dim))
        self._r = np.empty(0)
        self._r_mean = 0.0
        self._r_scale = 1.0

    # --- policy ---------------------------------------------------------------------------------

    def _log_diag(self) -> torch.Tensor:
        c = self.config  # CleanRL's smooth squashing of the log std into [min, max]
        return c.log_std_min + 0.5 * (c.log_std_max - c.log_std_min) * (
            torch.tanh(self._log_std_raw) + 1.0
        )

    def _scale_tril(self, log_diag: torch.Tensor) -> torch.Tensor:
        scale_tril = torch.diag(torch.exp(log_diag))
        if self._tril_raw is not None:
            scale_tril = scale_tril + torch.tril(self._tril_raw, diagonal=-1)
        return scale_tril

    def rsample(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterized actions a = tanh(mu + L eps) and their log pi(a) (f_phi of eq. 10)."""
        log_diag = self._log_diag()
        eps = torch.randn(n, self.dim, generator=self._gen, dtype=_DTYPE)
        u = self._mu + eps @ self._scale_tril(log_diag).T
        return torch.tanh(u), _squashed_log_prob(eps, u, log_diag)

    def sample(self, n: int) -> np.ndarray:
        """``n`` actions from the current policy, shape ``(n, dim)``, strictly inside (-1, 1)."""
        if not _is_int(n) or n < 0:
            raise ValueError(f"n = {n!r}: must be an int >= 0")
        with torch.no_grad(), _torch_threads(self.config.torch_threads):
            a, _ = self.rsample(int(n))
        return np.clip(a.numpy(), -1.0 + _BOX_MARGIN, 1.0 - _BOX_MARGIN)

    def log_prob(self, x_unit: np.ndarray) -> np.ndarray:
        """log pi(x) of the squashed policy (a density on the box, tanh-corrected), shape (n,).

        Points must lie in the open box (-1, 1)^dim.
        """
        x = self._check_x(x_unit, "x_unit")
        if np.any(np.abs(x) >= 1.0):
            raise ValueError("x_unit: log_prob needs points inside the open box (-1, 1)^dim")
        with torch.no_grad(), _torch_threads(self.config.torch_threads):
            u = torch.from_numpy(np.arctanh(x))
            log_diag = self._log_diag()
            z = torch.linalg.solve_triangular(
                self._scale_tril(log_diag), (u - self._mu).T, upper=False
            ).T
            return _squashed_log_prob(z, u, log_diag).numpy()

    def policy_mean(self) -> np.ndarray:
        """``tanh(mu)``, shape (dim,): the per-coordinate median of the policy (not its mean)."""
        with torch.no_grad():
            return torch.tanh(self._mu).numpy().copy()

    def policy_std(self) -> np.ndarray:
        """Per-coordinate standard deviation of the squashed action ``a = tanh(u)``, shape (dim,).

        Exact up to quadrature error (~1e-6): ``E[tanh(u_i)^k]`` on a fixed grid over the marginal
        ``u_i ~ N(mu_i, ||L_i||^2)``.
        """
        with torch.no_grad():
            mu = self._mu.detach().numpy()
            sd_u = torch.linalg.vector_norm(self._scale_tril(self._log_diag()), dim=1).numpy()
        t = np.linspace(-8.0, 8.0, 4001)
        w = np.exp(-0.5 * t**2)
        w /= w.sum()
        a = np.tanh(mu[:, None] + sd_u[:, None] * t[None, :])
        m1 = a @ w
        return np.sqrt(np.maximum(a**2 @ w - m1**2, 0.0))

    # --- data -----------------------------------------------------------------------------------

    def _check_x(self, x_unit: np.ndarray, name: str) -> np.ndarray:
        x = np.array(x_unit, dtype=np.float64)  # a private, writable copy
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"{name}: expected shape (n, {self.dim}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name}: contains NaN or inf")
        return x

    def _check_rewards(self, rewards: np.ndarray, n: int) -> np.ndarray:
        r = np.array(rewards, dtype=np.float64)
        if r.shape != (n,):
            raise ValueError(f"rewards: expected shape ({n},), got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError("rewards: contains NaN or inf")
        return r

    def _renormalize(self) -> None:
        # Rewards normalized by the mean and std of everything stored (the paper's future work);
        # recomputed from the data on every change, so relabelled rewards are accounted for.
        self._r_mean = float(self._r.mean()) if len(self._r) else 0.0
        std = float(self._r.std()) if len(self._r) else 1.0
        self._r_scale = max(std, self.config.min_reward_std)

    def observe(self, x_unit: np.ndarray, rewards: np.ndarray, actor: bool = True) -> None:
        """Store new runs ``(x, r)`` and train: ``steps_per_sample * len(x)`` gradient steps.

        ``x_unit`` has shape (n, dim) in the closed box [-1, 1]^dim; ``rewards`` shape (n,).
        Every sample ever observed is kept and used in every later step. With ``actor=False``
        only the critics are trained (see `update`).
        """
        x = self._check_x(x_unit, "x_unit")
        if np.any(np.abs(x) > 1.0 + 1e-9):
            raise ValueError("x_unit: points must lie in the unit box [-1, 1]^dim")
        r = self._check_rewards(rewards, len(x))
        self._x = np.concatenate([self._x, np.clip(x, -1.0, 1.0)])
        self._r = np.concatenate([self._r, r])
        self._renormalize()
        self.update(self.config.steps_per_sample * len(x), actor=actor)

    def relabel(self, rewards: np.ndarray) -> None:
        """Replace the rewards of all stored samples (in the order of ``x_unit_``); no training.

        The reward can depend on a drifting SVM; call `update` (or the next `observe`) to refit.
        The reward normalization changes at once, so until then `predict_reward` is the old
        normalized fit mapped through the new mean and scale.
        """
        self._r = self._check_rewards(rewards, len(self._r))
        self._renormalize()

    # --- learning -------------------------------------------------------------------------------

    def _q(self, a: torch.Tensor) -> torch.Tensor:
        """Normalized critic outputs, shape (k, n)."""
        return self._critics(a)

    def update(self, n_steps: int, actor: bool = True) -> None:
        """``n_steps`` critic steps over the stored data, then (``actor``) the actor and temperature steps.

        With gamma = 0 the critic's target does not depend on the policy, so fitting the critic
        first and then improving the actor against it is the same algorithm as interleaving them;
        and a critic fitted for itself alone (``actor=False``, the trainer's post-hoc critic) is the
        same critic, bit for bit, without the actor steps that would follow it.
        """
        if not _is_int(n_steps) or n_steps < 0:
            raise ValueError(f"n_steps = {n_steps!r}: must be an int >= 0")
        if len(self._x) == 0 or n_steps == 0:
            return
        with _torch_threads(self.config.torch_threads):
            self._fit_critics(int(n_steps))
            if actor:
                self._improve_policy(math.ceil(n_steps / self.config.critic_steps_per_actor_step))

    def _fit_critics(self, n_steps: int) -> None:
        # Critic, eq. 9 with gamma = 0: a plain regression of the observed reward. The paper's
        # eq. 6/9 put the entropy term inside the critic's target (r - log pi); we follow SAC
        # practice instead: the critic regresses r alone and the entropy enters the actor loss,
        # so Q stays an estimate of the reward (rbar, needed by eq. 12 and the daemon).
        x = torch.from_numpy(self._x)
        y = torch.from_numpy((self._r - self._r_mean) / self._r_scale)
        n, batch = len(x), self.config.batch_size
        for _ in range(n_steps):
            if n > batch:
                idx = torch.randperm(n, generator=self._gen)[:batch]
                xb, yb = x[idx], y[idx]
            else:
                xb, yb = x, y
            loss = 0.5 * ((self._q(xb) - yb) ** 2).mean(dim=1).sum()
            self._critic_opt.zero_grad()
            loss.backward()
            self._critic_opt.step()

    def _improve_policy(self, n_steps: int) -> None:
        # Actor, eq. 7 and 10: minimize E[alpha log pi(a) - min_k Q_k(a)] by reparameterization;
        # temperature as in SAC (SB3's form: the gradient on log alpha does not scale with alpha).
        c = self.config
        for p in self._critic_params:  # the critics are fixed here: no gradients into them
            p.requires_grad_(False)
        try:
            for _ in range(n_steps):
                a, log_pi = self.rsample(c.actor_batch_size)
                alpha = self._log_alpha.detach().exp()
                loss = (alpha * log_pi - self._q(a).min(dim=0).values).mean()
                if c.autotune_alpha:  # detached parts: the two losses share one backward pass
                    entropy_gap = log_pi.detach() + self._target_entropy
                    loss = loss - (self._log_alpha * entropy_gap).mean()
                self._policy_opt.zero_grad()
                loss.backward()
                self._policy_opt.step()
        finally:
            for p in self._critic_params:
                p.requires_grad_(True)

    # --- the critic as a reward estimate ---------------------------------------------------------

    def predict_reward(self, x_unit: np.ndarray) -> np.ndarray:
        """The critic's reward estimate ``rbar(x)`` in reward units, shape (n,).

        ``min_k Q_k(x) * reward_scale + reward_mean``. Not clipped: although true rewards are
        ``-|f_hat| <= 0``, a regression can predict > 0; callers that need ``|rbar|`` (eq. 12, 15)
        should take it explicitly. Points outside [-1, 1]^dim are extrapolated, unchecked.
        Before any `observe` it returns 0 everywhere (the last layer starts at zero).
        """
        x = self._check_x(x_unit, "x_unit")
        with torch.no_grad(), _torch_threads(self.config.torch_threads):
            q = self._q(torch.from_numpy(x)).min(dim=0).values
        return q.numpy() * self._r_scale + self._r_mean

    def export_critic(self) -> dict:
        """The critic as plain numpy for the model file (no torch objects; arrays are copies).

        ``{"critics": [layers_0, ...], "twins": k, "activation": "relu", "out_mean": float,
        "out_scale": float}``, each ``layers_k = [(W0, b0), (W1, b1), ...]`` of float64 arrays with
        ``W`` of shape (out, in): Linear -> ReLU -> ... -> Linear (no ReLU after the last). With a
        single critic, ``"layers"`` holds the same list as ``"critics"[0]``. Prediction =
        ``min over k of (mlp_k(x) * out_scale + out_mean)``, as `mavguard.model.CriticParams` evaluates it.
        """
        k = self._critics.weights[0].shape[0]
        critics = [
            [
                (
                    weight[j].detach().numpy().astype(np.float64, copy=True),
                    bias[j, 0].detach().numpy().astype(np.float64, copy=True),
                )
                for weight, bias in zip(self._critics.weights, self._critics.biases)
            ]
            for j in range(k)
        ]
        export = {
            "critics": critics,
            "twins": len(critics),
            "activation": "relu",
            "out_mean": float(self._r_mean),
            "out_scale": float(self._r_scale),
        }
        if len(critics) == 1:
            export["layers"] = critics[0]
        return export

    # --- read-only fitted state -----------------------------------------------------------------

    @property
    def n_samples_(self) -> int:
        """Number of stored samples."""
        return len(self._x)

    @property
    def x_unit_(self) -> np.ndarray:
        """Copy of the stored inputs, shape (n_samples_, dim), in the order `relabel` expects."""
        return self._x.copy()

    @property
    def rewards_(self) -> np.ndarray:
        """Copy of the stored rewards, shape (n_samples_,)."""
        return self._r.copy()

    @property
    def alpha_(self) -> float:
        """Current entropy temperature."""
        return float(self._log_alpha.detach().exp())

    @property
    def target_entropy_(self) -> float:
        """The target entropy in use (``-dim`` unless configured)."""
        return self._target_entropy

