"""The PgNN: depth -> energy-minimising speed, trained with the stationarity condition as physics.

Architecture (paper): three hidden layers 64/128/128, each Linear -> BatchNorm -> ReLU, input
depth, output speed. Loss (the stationarity condition the paper intends, facts file):

    L = mean_i (v*_i - v_i)^2 + lambda * sum_j (dE/dv (v_j; c(d_j)))^2

where c(d) are the energy polynomial's coefficients at depth d. The physics term is evaluated at
the *predicted* speed (the public code's unsquared term and the paper's term at the label are
both wrong), at the labelled depths and at `collocation` depths between them, whose coefficients
are interpolated from the labelled depths' fits (`dataset.coeffs_at`): that is how the physics
reaches depths no label covers. Depths whose minimum lies on the edge of the trackable range
(dE/dv != 0 there) get no physics term. lambda = 0 gives the plain ANN of the ablation.
Inputs and outputs are standardised inside the module, so the saved weights are all a user needs.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import msgspec
import numpy as np

from evplanner import machine
from evplanner.errors import ConfigError
from evplanner.pgnn.dataset import Dataset, DepthFit, coeffs_at, minimise
from evplanner.safepath import atomic_output


class TrainParams(msgspec.Struct, frozen=True):
    hidden: tuple[int, ...] = (64, 128, 128)
    physics_lambda: float = 1e-4
    epochs: int = 2000
    lr: float = 0.01
    seed: int = 0
    collocation_per_gap: int = 4
    """Unlabelled depths between two neighbouring labelled ones, for the physics term."""


class ModelInfo(msgspec.Struct, frozen=True):
    kind: str
    params: TrainParams
    train_depths_m: list[float]
    depth_range_m: tuple[float, float]
    input_mean: float
    input_std: float
    output_mean: float
    output_std: float
    train_seconds: float
    final_loss: float
    final_mse: float
    final_physics: float


def _torch():
    import torch

    return torch


def build_net(hidden=(64, 128, 128)):
    torch = _torch()
    layers, width = [], 1
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.BatchNorm1d(h), torch.nn.ReLU()]
        width = h
    layers.append(torch.nn.Linear(width, 1))
    return torch.nn.Sequential(*layers)


def _poly_grad(coeffs, v):
    """dE/dv for a batch: coeffs (n, 6) torch, v (n,) torch."""
    k = coeffs.shape[1]
    powers = torch_stack_powers(v, k - 1)
    j = _torch().arange(1, k, dtype=v.dtype)
    return (coeffs[:, 1:] * j * powers).sum(dim=1)


def torch_stack_powers(v, n):
    torch = _torch()
    return torch.stack([v**i for i in range(n)], dim=1)


def physics_points(fits: list[DepthFit], per_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Depths (labelled and collocation) where the physics term applies, and their coefficients:
    only where the (interpolated) polynomial has an interior minimum on the speeds both of its
    source fits cover (a blend with the 1 m fit, valid to 1.5 m/s only, says nothing faster)."""
    ds = sorted(f.depth_m for f in fits)
    pts = list(ds)
    for a, b in zip(ds[:-1], ds[1:]):
        pts += list(np.linspace(a, b, per_gap + 2)[1:-1])
    by_depth = sorted(fits, key=lambda f: f.depth_m)
    depths, coeffs = [], []
    for d in sorted(pts):
        c = coeffs_at(fits, d)
        # The blend of two fits holds only where both do: the speeds both were fitted on.
        i = int(np.clip(np.searchsorted(ds, d, side="right") - 1, 0, len(ds) - 1))
        a, b = by_depth[i], by_depth[min(i + 1, len(ds) - 1)] if d > by_depth[i].depth_m else by_depth[i]
        lo, hi = max(a.v_min_m_s, b.v_min_m_s), min(a.v_max_m_s, b.v_max_m_s)
        _, interior = minimise(c, lo, hi)
        if interior:
            depths.append(d)
            coeffs.append(c)
    return np.array(depths, dtype=np.float64), np.array(coeffs, dtype=np.float64).reshape(-1, 6)


def _calibrate_batch_norm(net, x) -> None:
    """Set every batch norm's running statistics to the training batch's own (biased) ones.

    With a full batch of ~10 depths, PyTorch's running averages (unbiased variance, momentum)
    differ from the statistics training normalised with, and the differences compound over three
    layers: the eval-mode net then answers up to 25 % off its own training labels. After this,
    eval mode reproduces the trained outputs exactly."""
    torch = _torch()
    stats = {}
    hooks = [m.register_forward_hook(lambda mod, inp, out: stats.__setitem__(mod, inp[0].detach()))
             for m in net.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    net.train()
    with torch.no_grad():
        net(x)
    for h in hooks:
        h.remove()
    for mod, inp in stats.items():
        mod.running_mean.copy_(inp.mean(dim=0))
        mod.running_var.copy_(inp.var(dim=0, unbiased=False))


class SpeedModel:
    """A trained network (or the interpolation baseline) answering depth -> speed."""

    def __init__(self, info: ModelInfo, net=None, table: list[tuple[float, float]] | None = None, machine: dict | None = None):
        self.info, self.net, self.table = info, net, table
        self.machine = machine
        """The machine that trained it (`evplanner.machine.record()`; None: trained here and not
        yet saved, or saved before machine records): its weights are bit-exact only there."""
        self.torch_threads: int | None = None
        """PyTorch's intra-op threads in training (another count sums in another order)."""

    def speed_m_s(self, depth_m: float) -> tuple[float, bool]:
        """(speed, extrapolated). Raises ConfigError for depth <= 0 or not finite."""
        if not (isinstance(depth_m, (int, float)) and math.isfinite(depth_m) and depth_m > 0):
            raise ConfigError(f"depth must be a finite number > 0 m, got {depth_m!r}")
        lo, hi = self.info.depth_range_m
        extrapolated = not (lo - 1e-9 <= depth_m <= hi + 1e-9)
        d = min(max(depth_m, lo), hi)  # clamped: the answer outside the range is the edge's, flagged
        if self.table is not None:
            ds, vs = zip(*self.table)
            return float(np.interp(d, ds, vs)), extrapolated
        torch = _torch()
        with torch.no_grad():
            x = torch.tensor([[(d - self.info.input_mean) / self.info.input_std]], dtype=torch.float32)
            y = float(self.net(x)[0, 0]) * self.info.output_std + self.info.output_mean
        return y, extrapolated

    def save(self, path: str | Path) -> None:
        """`path`.npz (weights) and `path`.json (config, metrics), each replaced only when complete."""
        path = Path(path)
        arrays = {} if self.net is None else {k: v.detach().cpu().numpy() for k, v in self.net.state_dict().items()}
        with atomic_output(path.with_suffix(".npz")) as tmp:
            np.savez_compressed(tmp, **arrays)
        meta = {"info": msgspec.to_builtins(self.info), "table": self.table, "machine": self.machine or machine.record(),
                "torch_threads": self.torch_threads}
        with atomic_output(path.with_suffix(".json")) as tmp:
            tmp.write_text(json.dumps(meta, indent=1))


def load_model(path: str | Path) -> SpeedModel:
    path = Path(path)
    try:
        meta = json.loads(path.with_suffix(".json").read_text())
        info = msgspec.convert(meta["info"], ModelInfo)
    except (OSError, ValueError, KeyError, msgspec.ValidationError) as e:
        raise ConfigError(f"{path}: not a speed model ({e})") from None
    if meta.get("table") is not None:
        return SpeedModel(info, table=[tuple(x) for x in meta["table"]], machine=meta.get("machine"))
    torch = _torch()
    net = build_net(info.params.hidden)
    threads = meta.get("torch_threads")
    with np.load(path.with_suffix(".npz")) as z:
        net.load_state_dict({k: torch.from_numpy(z[k]) for k in z.files})
    net.eval()
    m = SpeedModel(info, net, machine=meta.get("machine"))
    m.torch_threads = threads
    return m


def interpolation_baseline(ds: Dataset, depths_m=None) -> SpeedModel:
    """The non-learned baseline: linear interpolation in the table of v* over the training depths."""
    fits = [f for f in ds.fits if depths_m is None or f.depth_m in depths_m]
    table = [(f.depth_m, f.v_star_m_s) for f in fits]
    info = ModelInfo("interp", TrainParams(physics_lambda=0.0, epochs=0), [f.depth_m for f in fits],
                     (fits[0].depth_m, fits[-1].depth_m), 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    return SpeedModel(info, table=table)


def train(ds: Dataset, params: TrainParams = TrainParams(), depths_m=None, progress: bool = False) -> SpeedModel:
    """Full-batch Adam on the labelled depths (all fitted depths, or `depths_m`)."""
    torch = _torch()
    from tqdm import tqdm

    torch.manual_seed(params.seed)
    np.random.seed(params.seed)
    fits = sorted((f for f in ds.fits if depths_m is None or f.depth_m in depths_m), key=lambda f: f.depth_m)
    if len(fits) < 2:
        raise ConfigError("training needs at least two depths")
    d = np.array([f.depth_m for f in fits])
    v = np.array([f.v_star_m_s for f in fits])
    in_mean, in_std = float(d.mean()), float(d.std() or 1.0)
    out_mean, out_std = float(v.mean()), float(v.std() or 1.0)
    pd, pc = physics_points(fits, params.collocation_per_gap)
    net = build_net(params.hidden)
    opt = torch.optim.Adam(net.parameters(), lr=params.lr)
    xd = torch.tensor((d - in_mean) / in_std, dtype=torch.float32)[:, None]
    yv = torch.tensor(v, dtype=torch.float32)
    xp = torch.tensor((pd - in_mean) / in_std, dtype=torch.float32)[:, None]
    cp = torch.tensor(pc, dtype=torch.float64)
    n_lab = len(d)
    t0 = time.perf_counter()
    mse = phys = loss = torch.tensor(0.0)
    net.train()
    use_physics = params.physics_lambda > 0 and len(pd) > 0
    for _ in tqdm(range(params.epochs), desc=f"train {'pgnn' if params.physics_lambda else 'ann'}", disable=not progress, unit="epoch"):
        opt.zero_grad()
        out = net(torch.cat([xd, xp])) if use_physics else net(xd)
        speed = out[:, 0] * out_std + out_mean
        mse = torch.mean((speed[:n_lab] - yv) ** 2)
        if use_physics:
            grad = _poly_grad(cp, speed[n_lab:].double())
            phys = torch.sum(grad**2).float()
        else:
            phys = torch.tensor(0.0)
        loss = mse + params.physics_lambda * phys
        loss.backward()
        opt.step()
    _calibrate_batch_norm(net, torch.cat([xd, xp]) if use_physics else xd)
    net.eval()
    info = ModelInfo(
        "pgnn" if params.physics_lambda > 0 else "ann", params, [float(x) for x in d], (float(d.min()), float(d.max())),
        in_mean, in_std, out_mean, out_std, time.perf_counter() - t0, float(loss.detach()), float(mse.detach()), float(phys.detach()),
    )
    m = SpeedModel(info, net)
    m.torch_threads = torch.get_num_threads()
    return m
