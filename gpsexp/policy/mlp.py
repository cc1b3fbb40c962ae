"""The paper's policy class (Section 5, first paragraph) as a torch module, and a numpy snapshot.

``GaussianMLP``: pi_theta(u | o) = N(mu_theta(o), Sigma_pi) with mu_theta a fully connected net
(default: one hidden layer with the soft rectifier a = log(1 + exp(z))), a linear output layer
for the mean, and a learned state-independent diagonal covariance
Sigma_pi = diag(exp(2 log_std)).  The paper does not give the hidden width; ``hidden=(40,)``
is our default.  ``hidden=()`` is a linear(-Gaussian) policy.

Observation normalization lives inside the module (buffers ``obs_mean``, ``obs_scale``, used as
(o - obs_mean) * obs_scale), so a saved module is usable on its own.  ``set_normalization(obs)``
sets obs_mean = mean(obs) and obs_scale = 1 / max(std(obs), 1e-3) per dimension (std over the
M points, biased; the floor keeps constant observation dimensions finite, as the reference's
whitening does, gps_reference 5.6).  Until it is called the normalization is the identity
(``normalized`` buffer 0; ``train_policy`` sets it from its data the first time).

The module is float64 (``train_policy`` trains a float32 copy by default and copies the weights
back).  ``numpy_policy()`` snapshots the weights into numpy arrays for the
rollout loop (no torch call per step); ``to_arrays`` / ``from_arrays`` are a pickle-free,
bit-exact checkpoint.

MLflow: ``mlflow.pytorch.log_model(model, name=..., input_example=np.zeros((B, dO)))`` works
with MLflow's default "pt2" format (``torch.export``; ``mlflow.pytorch.load_model`` then returns
a graph module computing the mean, without gpsexp).  torch.export specializes a batch size of 1:
with B = 1 the loaded module accepts only single states, so pass B >= 2 for any batch size.
Passing ``pip_requirements=["torch"]`` skips MLflow's requirement inference, which reloads the
model in a subprocess (tens of seconds on a loaded machine).
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from gpsexp.schema.policy import ACTIVATIONS, PolicyConfig

_DEFAULT = PolicyConfig()  # the schema's defaults of the network's shape

__all__ = ["GaussianMLP", "NumpyPolicy", "ACTIVATIONS", "NORMALIZATION_STD_FLOOR"]

NORMALIZATION_STD_FLOOR = 1e-3
# torch's softplus returns z itself above `threshold` (default 20, an error of log1p(e^-20) ~ 2e-9);
# at 40 the error e^-40 ~ 4e-18 is below float64 round-off of z, so the torch forward is the exact
# log(1 + exp(z)) of the paper (and np.logaddexp(0, z) of the numpy snapshot) to round-off.
_SOFTPLUS_THRESHOLD = 40.0
_DTYPE = torch.float64


def _check_int(name: str, v, lo: int) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < lo:
        raise ValueError(f"{name}: must be an integer >= {lo}, got {v!r}")
    return int(v)


def _check_hidden(hidden) -> tuple[int, ...]:
    if isinstance(hidden, (int, np.integer)) and not isinstance(hidden, bool):
        hidden = (hidden,)
    try:
        widths = tuple(hidden)
    except TypeError:
        raise ValueError(f"hidden: must be a sequence of positive integer widths, got {hidden!r}") from None
    for w in widths:
        if isinstance(w, (bool, np.bool_)) or not isinstance(w, (int, np.integer)) or w < 1:
            raise ValueError(
                f"hidden: widths must be positive integers (() for a linear policy), got {hidden!r}"
            )
    return tuple(int(w) for w in widths)


class GaussianMLP(nn.Module):
    """Gaussian policy pi(u|o) = N(mu(o), diag(exp(2 log_std))), float64.

    dO observation dims, dU action dims, ``hidden`` widths of the hidden layers (() = linear),
    ``activation`` in ``ACTIVATIONS`` (the paper: "softplus"), ``init_std`` the initial standard
    deviation of every action dimension.  ``seed`` (optional, our addition): initialise the
    weights from a private torch.Generator (else from torch's global RNG).

    Initialisation: weights N(0, 1/fan_in) (LeCun normal), biases 0.
    Parameters: ``layers`` (nn.Linear list, the last one the mean output), ``log_std`` (dU,).
    Buffers: ``obs_mean`` (dO,), ``obs_scale`` (dO,), ``normalized`` (scalar, 1. once set).
    """

    def __init__(self, dO: int, dU: int, hidden=tuple(_DEFAULT.hidden), activation: str = _DEFAULT.activation,
                 init_std: float = _DEFAULT.init_std, seed: int | None = None, clock: int = 0,
                 horizon: int | None = None):
        super().__init__()
        dO = _check_int("dO", dO, 1)
        dU = _check_int("dU", dU, 1)
        self.clock = _check_int("clock", clock, 0)
        if self.clock and (horizon is None or int(horizon) < 1):
            raise ValueError(f"horizon: a clocked network (clock={clock}) needs its horizon T >= 1, got {horizon!r}")
        self.horizon = int(horizon) if self.clock else None
        if self.clock and dO <= 2 * self.clock:
            raise ValueError(f"dO: the inputs of a clocked network (clock={clock}) are the observation and "
                             f"{2 * self.clock} clock features, so dO > {2 * self.clock}; got {dO}")
        hidden = _check_hidden(hidden)
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation: must be one of {ACTIVATIONS}, got {activation!r}")
        try:
            init_std = float(init_std)
        except (TypeError, ValueError):
            raise ValueError(f"init_std: must be a finite number > 0, got {init_std!r}") from None
        if not (math.isfinite(init_std) and init_std > 0):
            raise ValueError(f"init_std: must be a finite number > 0, got {init_std!r}")
        self.dO, self.dU, self.hidden, self.activation = dO, dU, hidden, activation
        widths = (dO,) + hidden + (dU,)
        self.layers = nn.ModuleList(  # skip torch's own init (it would draw from the global RNG)
            torch.nn.utils.skip_init(nn.Linear, a, b, dtype=_DTYPE) for a, b in zip(widths[:-1], widths[1:])
        )
        gen = None if seed is None else torch.Generator().manual_seed(int(seed))
        with torch.no_grad():
            for layer in self.layers:
                layer.weight.normal_(0.0, 1.0 / math.sqrt(layer.in_features), generator=gen)
                layer.bias.zero_()
        self.log_std = nn.Parameter(torch.full((dU,), math.log(init_std), dtype=_DTYPE))
        self.register_buffer("obs_mean", torch.zeros(dO, dtype=_DTYPE))
        self.register_buffer("obs_scale", torch.ones(dO, dtype=_DTYPE))
        self.register_buffer("normalized", torch.zeros((), dtype=_DTYPE))

    # ------------------------------------------------------------------ config
    def config(self) -> dict:
        """Constructor arguments that rebuild this architecture: dO (the inputs), dU, hidden (list),
        activation, and for a clocked network clock and horizon (``gpsexp.policy.clock``)."""
        out = {"dO": self.dO, "dU": self.dU, "hidden": list(self.hidden), "activation": self.activation}
        if self.clock:
            out.update(clock=self.clock, horizon=self.horizon)
        return out

    def _act(self, z: torch.Tensor) -> torch.Tensor:
        if self.activation == "softplus":
            return F.softplus(z, beta=1.0, threshold=_SOFTPLUS_THRESHOLD)
        if self.activation == "relu":
            return torch.relu(z)
        return torch.tanh(z)

    # ------------------------------------------------------------------ normalization
    @property
    def is_normalized(self) -> bool:
        """True once ``set_normalization`` has been called (or loaded)."""
        return bool(self.normalized.item() != 0)

    def set_normalization(self, obs) -> None:
        """obs_mean = mean(obs), obs_scale = 1/max(std(obs), 1e-3) per dim; obs (M, dO), M >= 1."""
        o = _as_obs_array(obs, self.dO)
        with torch.no_grad():
            self.obs_mean.copy_(torch.from_numpy(o.mean(axis=0)))
            self.obs_scale.copy_(torch.from_numpy(1.0 / np.maximum(o.std(axis=0), NORMALIZATION_STD_FLOOR)))
            self.normalized.fill_(1.0)

    def refit_normalization(self, obs) -> None:
        """Set the normalization from obs (as ``set_normalization``) and fold the change into the
        first layer, so that the network computes the same function: with the old (m, s) and the
        new (m', s'), h = (o - m) s = h' s / s' + (m' - m) s, so W1' = W1 diag(s / s') and
        b1' = b1 + W1 ((m' - m) s). A never normalized module is just normalized."""
        if not self.is_normalized:
            self.set_normalization(obs)
            return
        with torch.no_grad():
            m_old, s_old = self.obs_mean.clone(), self.obs_scale.clone()
            self.set_normalization(obs)
            first = self.layers[0]
            first.bias.add_(first.weight @ ((self.obs_mean - m_old) * s_old))
            first.weight.mul_((s_old / self.obs_scale)[None, :])

    # ------------------------------------------------------------------ policy
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Mean action mu(o): obs (B, dO) float64 tensor -> (B, dU)."""
        return self.forward_normalized((obs - self.obs_mean) * self.obs_scale)

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """(obs - obs_mean) * obs_scale, (B, dO)."""
        return (obs - self.obs_mean) * self.obs_scale

    def forward_normalized(self, h: torch.Tensor) -> torch.Tensor:
        """The mean from already normalized observations h = normalize(obs), (B, dO) -> (B, dU)."""
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < last:
                h = self._act(h)
        return h

    def cov(self) -> torch.Tensor:
        """Sigma_pi = diag(exp(2 log_std)), (dU, dU)."""
        return torch.diag(torch.exp(2.0 * self.log_std))

    def numpy_policy(self) -> "NumpyPolicy":
        """Snapshot of the current weights as numpy arrays (later training does not change it); a
        clocked network's is wrapped in a ``ClockedPolicy`` (the callers pass observations)."""
        npol = self._numpy()
        if self.clock:
            from gpsexp.policy.clock import ClockedPolicy

            return ClockedPolicy(npol, self.horizon, self.clock)
        return npol

    def _numpy(self) -> "NumpyPolicy":
        return NumpyPolicy(
            [l.weight.detach().numpy().copy() for l in self.layers],
            [l.bias.detach().numpy().copy() for l in self.layers],
            self.obs_mean.detach().numpy().copy(),
            self.obs_scale.detach().numpy().copy(),
            self.log_std.detach().numpy().copy(),
            self.activation,
        )

    # ------------------------------------------------------------------ checkpoints
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every parameter and buffer as a float64 numpy copy, keyed by its state_dict name
        (``layers.0.weight``, ..., ``log_std``, ``obs_mean``, ``obs_scale``, ``normalized``)."""
        return {k: v.detach().cpu().numpy().copy() for k, v in self.state_dict().items()}

    @classmethod
    def from_arrays(cls, d: dict, **config) -> "GaussianMLP":
        """Inverse of ``to_arrays`` (bit-exact). ``config`` as ``config()``; dO, dU and hidden
        default to what the array shapes say, activation to "softplus" (it is not in the arrays)."""
        n_layers = sum(1 for k in d if k.startswith("layers.") and k.endswith(".weight"))
        if n_layers < 1 or "log_std" not in d:
            raise ValueError(f"from_arrays: expected keys layers.<i>.weight/bias and log_std, got {sorted(d)}")
        shapes = [np.shape(d[f"layers.{i}.weight"]) for i in range(n_layers)]
        inferred = {"dO": int(shapes[0][1]), "dU": int(shapes[-1][0]),
                    "hidden": [int(s[0]) for s in shapes[:-1]]}
        cfg = {**inferred, "activation": "softplus", **config}
        for key in ("dO", "dU"):
            if int(cfg[key]) != inferred[key]:
                raise ValueError(f"from_arrays: {key}={cfg[key]} does not match the arrays' {inferred[key]}")
        if list(cfg["hidden"]) != inferred["hidden"]:
            raise ValueError(f"from_arrays: hidden={list(cfg['hidden'])} does not match the arrays' {inferred['hidden']}")
        model = cls(**cfg)
        model.load_arrays(d)
        return model

    def load_arrays(self, d: dict) -> "GaussianMLP":
        """Load ``to_arrays`` output into this module (shapes must match); returns self."""
        own = self.state_dict()
        missing = sorted(set(own) - set(d))
        if missing:
            raise ValueError(f"load_arrays: missing arrays {missing}")
        new = {}
        for k, v in own.items():
            a = np.asarray(d[k], dtype=np.float64)
            if a.shape != tuple(v.shape):
                raise ValueError(f"load_arrays: {k} has shape {a.shape}, expected {tuple(v.shape)}")
            new[k] = torch.from_numpy(a.copy())
        self.load_state_dict(new)
        return self


def _as_obs_array(obs, dO: int) -> np.ndarray:
    o = obs.detach().cpu().numpy() if isinstance(obs, torch.Tensor) else obs
    o = np.asarray(o, dtype=np.float64)
    if o.ndim != 2 or o.shape[1] != dO or o.shape[0] < 1:
        raise ValueError(f"obs: expected shape (M, {dO}) with M >= 1, got {o.shape}")
    if not np.isfinite(o).all():
        raise ValueError("obs: non-finite value")
    return o


class NumpyPolicy:
    """A numpy snapshot of a ``GaussianMLP`` for the rollout loop.

    ``mean(obs (..., dO)) -> (..., dU)``; ``act(obs (dO,), xi (dU,)) -> mean + std * xi``
    (xi standard normal noise); ``std`` (dU,), ``cov`` (dU, dU).  The normalization is folded
    into the first layer (W1 diag(scale), b1 - W1 diag(scale) mean), which changes the result
    only by round-off.  ``act`` runs on preallocated augmented buffers: each layer is one
    matrix-vector product [W b] [h; 1] written into the next layer's buffer, and the last one is
    [W b diag(std)] [h; 1; xi], so one action costs 2 + 2 (hidden layers) numpy calls and one
    allocation (the returned array).  Not thread-safe (shared buffers).
    """

    def __init__(self, weights, biases, obs_mean, obs_scale, log_std, activation="softplus"):
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation: must be one of {ACTIVATIONS}, got {activation!r}")
        self._args = (weights, biases, obs_mean, obs_scale, log_std, activation)
        W = [np.asarray(w, dtype=np.float64) for w in weights]
        b = [np.asarray(x, dtype=np.float64) for x in biases]
        W0 = W[0] * np.asarray(obs_scale, dtype=np.float64)[None, :]
        b[0] = b[0] - W0 @ np.asarray(obs_mean, dtype=np.float64)
        W[0] = W0
        self.weights = [np.ascontiguousarray(w) for w in W]
        self.biases = b
        self.activation = activation
        self.dO = W[0].shape[1]
        self.dU = W[-1].shape[0]
        self.std = np.exp(np.asarray(log_std, dtype=np.float64))
        self.cov = np.diag(self.std ** 2)
        # act(): buffer l holds [input of layer l; 1] (the last also xi), matrices [W b (diag std)]
        self._aug_w = [np.ascontiguousarray(np.hstack([w, x[:, None]])) for w, x in zip(W[:-1], b[:-1])]
        self._aug_w.append(np.ascontiguousarray(np.hstack([W[-1], b[-1][:, None], np.diag(self.std)])))
        sizes = [w.shape[1] for w in W]
        self._bufs = [np.ones(n + 1) for n in sizes[:-1]] + [np.ones(sizes[-1] + 1 + self.dU)]
        self._inp = self._bufs[0][: self.dO]
        self._hid = [buf[:n] for buf, n in zip(self._bufs[1:], sizes[1:])]
        self._xi = self._bufs[-1][sizes[-1] + 1:]

    def __getstate__(self):  # pickling (e.g. to joblib workers) rebuilds the buffer views
        return self._args

    def __setstate__(self, args):
        self.__init__(*args)

    def _nonlin(self, h: np.ndarray) -> np.ndarray:
        if self.activation == "softplus":
            return np.logaddexp(0.0, h, out=h)
        if self.activation == "relu":
            return np.maximum(h, 0.0, out=h)
        return np.tanh(h, out=h)

    def mean(self, obs) -> np.ndarray:
        """Mean action for obs (..., dO) -> (..., dU)."""
        o = np.asarray(obs, dtype=np.float64)
        if o.ndim < 1 or o.shape[-1] != self.dO:
            raise ValueError(f"obs: expected shape (..., {self.dO}), got {o.shape}")
        h = o.reshape(-1, self.dO)
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            h = h @ w.T
            h += b
            self._nonlin(h)
        u = h @ self.weights[-1].T
        u += self.biases[-1]
        return u.reshape(o.shape[:-1] + (self.dU,))

    def act(self, obs: np.ndarray, xi: np.ndarray | None = None) -> np.ndarray:
        """u = mu(obs) + std * xi for one observation obs (dO,) (no checks: hot loop);
        xi (dU,) standard normal noise, or None for the mean. Returns a new (dU,) array."""
        self._inp[:] = obs
        for w, buf, out in zip(self._aug_w, self._bufs, self._hid):
            np.dot(w, buf, out=out)
            self._nonlin(out)
        if xi is None:
            self._xi[:] = 0.0
        else:
            self._xi[:] = xi
        return np.dot(self._aug_w[-1], self._bufs[-1])
