"""A linear probe of what frame features know about where the moved object will be.

On a play corpus that records the moved object's world position (observation.environment_state),
ridge regression maps a frame's features (both views, concatenated) to the object's position k
steps later. Fitted on the training episodes and scored (R^2) on held-out ones, split by episode
exactly as the world-model teacher splits its corpus, so no probed frame was a teacher's training
frame. Features compared: the world-model teacher's, its control twin's, and the student's own
(mean-pooled image tokens of each view, the very features the projector aligns), beside the
reference of copying the present position: features only beat it by knowing where things go.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from harness.errors import ThawError

# ridge penalties per frame on standardised features, the probe's one choice, made by cross-validation
# over the training episodes (never the held-out ones)
ALPHAS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
FOLDS = 3


@dataclass
class ProbeData:
    """Frames every `stride` steps: their indices (episode position, frame), the object's position
    now and `horizon` steps later (clamped to the episode end), and the episode of each."""

    frames: list[tuple[int, int]]
    now: np.ndarray  # [N, 3]
    future: np.ndarray  # [N, 3]
    episode: np.ndarray  # [N] episode_index


def probe_data(ds, horizon: int, stride: int = 1) -> ProbeData:
    """From a `harness.data.dataset.FrameDataset` over a corpus that records object positions."""
    frames, now, future, episode = [], [], [], []
    for e, ep in enumerate(ds.source.episodes):
        if ep.env_state is None:
            raise ThawError(f"dataset '{ds.source.root}' records no object positions (observation.environment_state); "
                            "a play corpus made by `thaw data generate --kind play` does")
        T = ep.length
        for t in range(0, T, stride):
            frames.append((e, t))
            now.append(ep.env_state[t])
            future.append(ep.env_state[min(t + horizon, T - 1)])
            episode.append(ep.index)
    if not frames:
        raise ThawError("the corpus has no frames to probe")
    return ProbeData(frames, np.stack(now), np.stack(future), np.asarray(episode))


def ridge_fit(x: np.ndarray, y: np.ndarray, alpha: float = 1e-2):
    """A ridge map on standardised features (constant ones dropped), penalty alpha per frame; returns
    predict(x) -> y."""
    x = x.astype(np.float64)
    mu, sd = x.mean(0), x.std(0)
    keep = sd > 1e-6 * max(float(sd.max(initial=0.0)), 1e-12)
    z = (x[:, keep] - mu[keep]) / sd[keep]
    y_mu = y.mean(0)
    w = np.linalg.solve(z.T @ z + alpha * len(z) * np.eye(z.shape[1]), z.T @ (y - y_mu))

    def predict(x_new: np.ndarray) -> np.ndarray:
        return ((x_new.astype(np.float64)[:, keep] - mu[keep]) / sd[keep]) @ w + y_mu

    return predict


def r2(y: np.ndarray, pred: np.ndarray) -> float:
    """Coefficient of determination over all output dimensions together (1 is perfect, 0 predicting the
    mean): a height that barely varies does not dominate, as it would in a per-dimension average."""
    ss_res = float(((y - pred) ** 2).sum())
    ss_tot = float(((y - y.mean(0)) ** 2).sum())
    return 1.0 - ss_res / max(ss_tot, 1e-12)


def choose_alpha(x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> float:
    """The penalty of ALPHAS with the best R^2 over folds of whole episodes (`groups`) of the training set."""
    ids = np.unique(groups)
    if len(ids) < 2:
        return ALPHAS[len(ALPHAS) // 2]
    fold = {e: i % min(FOLDS, len(ids)) for i, e in enumerate(ids)}
    of = np.array([fold[g] for g in groups])

    def score(alpha: float) -> float:
        return float(np.mean([r2(y[of == k], ridge_fit(x[of != k], y[of != k], alpha)(x[of == k]))
                              for k in np.unique(of)]))

    return max(ALPHAS, key=score)


MIN_SPREAD = 1e-3  # m: held-out positions that vary less than this leave R^2 undefined (0/0)


def scores(y: np.ndarray, pred: np.ndarray) -> dict[str, float | None]:
    """Held-out error of predicted positions: RMSE (mm, over the 3 coordinates) and R^2, the latter None
    where the held-out positions barely vary (a still object: R^2 divides by almost nothing)."""
    rmse = float(np.sqrt(((y - pred) ** 2).sum(1).mean())) * 1e3
    spread = float(np.sqrt(((y - y.mean(0)) ** 2).sum(1).mean()))
    return {"rmse_mm": rmse, "r2": r2(y, pred) if spread >= MIN_SPREAD else None}


def probe_scores(features: dict[str, np.ndarray], data: ProbeData, train: np.ndarray, held: np.ndarray
                 ) -> dict[str, dict[str, float | None]]:
    """Held-out error of the future position from each feature set, and of copying the present position."""
    out = {}
    for name, f in features.items():
        alpha = choose_alpha(f[train], data.future[train], data.episode[train])
        out[name] = scores(data.future[held], ridge_fit(f[train], data.future[train], alpha)(f[held]))
    out["copy the present position"] = scores(data.future[held], data.now[held])
    return out


def _batches(ds, data: ProbeData, batch: int):
    for i in range(0, len(data.frames), batch):
        sel = data.frames[i:i + batch]
        images = np.stack([np.stack([ds._image(ds.source.frames(e, k)[t]) for k in ds.camera_keys]) for e, t in sel])
        yield sel, images


@torch.no_grad()
def teacher_features(model, ds, data: ProbeData, batch: int = 64) -> np.ndarray:
    """A harness FrameModel's per-view latents, concatenated: [N, V * D_t]."""
    out = [model.encode(torch.from_numpy(images)).flatten(1).numpy() for _, images in _batches(ds, data, batch)]
    return np.concatenate(out)


@torch.no_grad()
def student_features(policy, ds, data: ProbeData, layer: int | None = None, batch: int = 16) -> np.ndarray:
    """A student's mean-pooled image tokens of each view at `layer` (default: its last), concatenated:
    [N, V * D_s]; the features the projector maps to the teacher's."""
    from harness.models.spans import pool_views

    policy.eval()
    layer = policy.backbone.num_layers if layer is None else layer
    out = []
    for sel, images in _batches(ds, data, batch):
        instructions = [ds.source.episodes[e].instructions[t] for e, t in sel]
        inputs = policy._inputs(torch.from_numpy(images), instructions)
        hidden = policy.backbone(inputs)
        pooled = pool_views(hidden[layer], policy.backbone.view_masks(inputs["input_ids"]))
        out.append(pooled.float().flatten(1).cpu().numpy())
    return np.concatenate(out)
