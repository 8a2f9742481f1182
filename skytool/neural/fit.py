"""Training the neural sky model with torch: deterministic, early-stopped, interruptible."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from skytool.errors import SkytoolError
from skytool.neural.data import SkySamples
from skytool.neural.encoding import ENCODINGS, encode_numpy, n_features
from skytool.neural.model import NeuralSkyModel, pixel_net_size


@dataclass
class FitConfig:
    """Hyperparameters of one fit. ``hidden`` lists the widths of the hidden layers (of the state
    network, for ``architecture="hyper"``); ``pixel_hidden`` is the per-pixel network's width."""

    hidden: tuple[int, ...] = (64, 64)
    activation: str = "silu"
    architecture: str = "hyper"
    pixel_hidden: int = 16
    epochs: int = 300
    batch: int = 8192
    lr: float = 3e-3
    patience: int = 40
    seed: int = 0
    val_fraction: float = 0.1
    bright_weight: float = 1.0
    max_time_s: float | None = None
    progress: bool = True


def _sequential(fan_in: int, hidden: tuple[int, ...], fan_out: int, activation: str) -> Any:
    import torch

    acts = {"silu": torch.nn.SiLU, "tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}
    layers: list[Any] = []
    for width in hidden:
        layers += [torch.nn.Linear(fan_in, width), acts[activation]()]
        fan_in = width
    layers.append(torch.nn.Linear(fan_in, fan_out))
    return torch.nn.Sequential(*layers)


def build_torch(
    encoding: str, hidden: tuple[int, ...], activation: str, architecture: str = "mlp", pixel_hidden: int = 16
) -> Any:
    """The network on encoded features (B, F) -> (B, 3), as :mod:`skytool.neural.model` describes it.

    ``mlp``: Linear/activation layers ending in 3 outputs. ``hyper``: the same on the sky-state
    features, ending in the weights of a per-pixel network on the view features.
    """
    import torch

    if architecture == "mlp":
        return _sequential(n_features(encoding), hidden, 3, activation)
    n_view, n_sky = ENCODINGS[encoding]
    act: Any = {"silu": torch.nn.functional.silu, "tanh": torch.tanh, "relu": torch.relu}[activation]

    class HyperSkyNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.state_net = _sequential(n_sky, hidden, pixel_net_size(n_view, pixel_hidden), activation)

        def forward(self, f: Any) -> Any:
            # split, not slices: the gradient of a split is one concatenation, that of four slices is four
            # zero-filled copies of the whole output (a fifth of a training step here)
            h_, b = pixel_hidden, f.shape[0]
            w1, b1, w2, b2 = self.state_net(f[:, n_view:]).split([h_ * n_view, h_, 3 * h_, 3], dim=1)
            w1, w2 = w1.reshape(b, h_, n_view), w2.reshape(b, 3, h_)
            # per-row products as broadcast multiply-and-sum: batched matmuls of 16x5 matrices are slow
            h = act((w1 * f[:, None, :n_view]).sum(dim=2) + b1)
            return (w2 * h[:, None, :]).sum(dim=2) + b2

    return HyperSkyNet()


def linear_layers(net: Any) -> list[Any]:
    """The Linear layers of a network from :func:`build_torch`, in order."""
    import torch

    return [m for m in net.modules() if isinstance(m, torch.nn.Linear)]


def output_transform(target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """eps, mean and std of log(max(L, 0) + eps) per channel; constant targets get std 1."""
    t = np.maximum(np.asarray(target, dtype=np.float64), 0.0)
    scale = np.mean(t, axis=0)
    eps = np.where(scale > 0, 1e-4 * scale, 1e-6)
    logs = np.log(t + eps)
    mean = logs.mean(axis=0)
    std = logs.std(axis=0)
    std = np.where(std > 1e-8, std, 1.0)
    return eps, mean, std


def sample_weights(samples: SkySamples, bright_weight: float) -> np.ndarray:
    """Per-sample loss weights 1 + b (L / mean L of its state)^2, normalised to mean 1.

    A log-radiance loss weighs every direction alike, while the envmap error (DOMAIN.md's relative
    RMSE) is dominated by the bright sky around the sun; the second term moves the fit towards it.
    """
    lum = np.maximum(samples.target, 0.0).mean(axis=1).astype(np.float64)
    counts = np.bincount(samples.state)
    state_mean = np.bincount(samples.state, weights=lum) / np.maximum(counts, 1)
    rel = lum / np.maximum(state_mean[samples.state], 1e-12)
    w = 1.0 + bright_weight * np.minimum(rel, 30.0) ** 2
    return (w / w.mean())[:, None].astype(np.float32)


def _loss(pred: Any, target: Any, weight: Any) -> Any:
    return (weight * (pred - target) ** 2).mean()


def split_validation(samples: SkySamples, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (train, val): whole sky states held out when there are enough, else pixels."""
    rng = np.random.default_rng(seed + 7919)
    ids = np.unique(samples.state)
    n_val = round(fraction * ids.size)
    if ids.size >= 10 and n_val >= 1:
        val_ids = rng.choice(ids, size=n_val, replace=False)
        val = np.isin(samples.state, val_ids)
    else:
        val = rng.random(samples.state.size) < max(fraction, 0.05)
    return ~val, val


def fit_model(samples: SkySamples, encoding: str, config: FitConfig) -> tuple[NeuralSkyModel, dict[str, Any]]:
    """Train a network on ``samples``; return the best model (by validation loss) and a training log.

    Ctrl-C stops training and keeps the best model so far. A loss that turns NaN/Inf or grows a
    thousandfold stops training with a message; the best model so far is kept if there is one.
    """
    import torch

    torch.manual_seed(config.seed)
    torch.use_deterministic_algorithms(True)
    eps, mean, std = output_transform(samples.target)
    feats = encode_numpy(samples.view, samples.sky, encoding)
    y = ((np.log(np.maximum(samples.target, 0.0) + eps) - mean) / std).astype(np.float32)
    wt = sample_weights(samples, config.bright_weight)
    train, val = split_validation(samples, config.val_fraction, config.seed)
    x_tr, y_tr, w_tr = (torch.from_numpy(a[train]) for a in (feats, y, wt))
    x_va, y_va, w_va = (torch.from_numpy(a[val]) for a in (feats, y, wt))
    batch = max(256, min(config.batch, x_tr.shape[0] // 64))  # at least ~64 steps per epoch
    net = build_torch(encoding, config.hidden, config.activation, config.architecture, config.pixel_hidden)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=max(2, config.patience // 4))
    gen = torch.Generator().manual_seed(config.seed)
    best_val, best_state, best_epoch = math.inf, None, -1
    first_loss = None
    stop_reason = "epochs"
    history: list[tuple[float, float]] = []
    t0 = time.perf_counter()
    bar = _progress(config)
    try:
        for epoch in range(config.epochs):
            train_loss = _epoch(net, opt, (x_tr, y_tr, w_tr), batch, gen)
            net.eval()
            with torch.no_grad():
                val_loss = float(_loss(net(x_va), y_va, w_va)) if x_va.shape[0] else train_loss
            history.append((train_loss, val_loss))
            first_loss = first_loss if first_loss is not None else train_loss
            if not (math.isfinite(train_loss) and math.isfinite(val_loss)) or train_loss > 1e3 * max(first_loss, 1e-6):
                stop_reason = f"diverged at epoch {epoch} (loss {train_loss:.3g})"
                break
            sched.step(val_loss)
            if val_loss < best_val:
                best_val, best_epoch = val_loss, epoch
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            if bar is not None:
                bar.update(1)
                bar.set_postfix(train=f"{train_loss:.2e}", val=f"{val_loss:.2e}", best=best_epoch)
            if epoch - best_epoch >= config.patience:
                stop_reason = f"early stop (no improvement for {config.patience} epochs)"
                break
            if config.max_time_s is not None and time.perf_counter() - t0 > config.max_time_s:
                stop_reason = f"time limit {config.max_time_s:g} s"
                break
    except KeyboardInterrupt:
        stop_reason = "interrupted (Ctrl-C): kept the best model so far"
    finally:
        if bar is not None:
            bar.close()
    if best_state is None:
        if stop_reason.startswith("interrupted"):
            raise KeyboardInterrupt  # before the first epoch ended: nothing to keep (exit 130, no file)
        raise SkytoolError(f"training {stop_reason}; no usable model (try a lower --lr)")
    net.load_state_dict(best_state)
    model = _to_model(net, encoding, config, mean, std, eps)
    log = {
        "stop_reason": stop_reason,
        "interrupted": stop_reason.startswith("interrupted"),
        # Cut short by --max-time or Ctrl-C, not by convergence (early stop) or the epoch budget.
        "stopped_early": stop_reason.startswith(("interrupted", "time limit")),
        "epochs_run": len(history),
        "best_epoch": best_epoch,
        "best_val_loss": best_val,
        "train_seconds": time.perf_counter() - t0,
        "n_train_samples": int(train.sum()),
        "n_val_samples": int(val.sum()),
        "loss": f"weighted MSE of standardised log radiance (bright weight {config.bright_weight:g})",
    }
    return model, log


def _epoch(net: Any, opt: Any, data: tuple[Any, Any, Any], batch: int, gen: Any) -> float:
    """One pass over the training rows in a random order, in batches; the mean training loss."""
    import torch

    x, y, w = data
    net.train()
    perm = torch.randperm(x.shape[0], generator=gen)
    total = 0.0
    for start in range(0, perm.numel(), batch):
        idx = perm[start : start + batch]
        opt.zero_grad(set_to_none=True)
        loss = _loss(net(x[idx]), y[idx], w[idx])
        loss.backward()
        opt.step()
        total += loss.item() * idx.numel()
    return total / max(1, perm.numel())


def _to_model(net: Any, encoding: str, config: FitConfig, mean: Any, std: Any, eps: Any) -> NeuralSkyModel:
    """The trained torch network as a :class:`NeuralSkyModel` (float64 weights); non-finite weights
    are an error."""
    weights = [
        (layer.weight.detach().double().numpy().copy(), layer.bias.detach().double().numpy().copy())
        for layer in linear_layers(net)
    ]
    if not all(np.all(np.isfinite(w)) for w, _ in weights):
        raise SkytoolError("training produced non-finite weights; try a lower --lr")
    pixel_hidden = config.pixel_hidden if config.architecture == "hyper" else 0
    return NeuralSkyModel(
        encoding,
        config.activation,
        weights,
        mean,
        std,
        eps,
        architecture=config.architecture,
        pixel_hidden=pixel_hidden,
    )


def _progress(config: FitConfig) -> Any:
    if not config.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=config.epochs, desc="fit-sky", unit="epoch", leave=False)
