"""Sequential comparison vs a fixed-size design: how many matched pairs the anytime-valid
confidence sequence uses, and how many a fixed design of the same power needs.

The sequence itself lives in harness.sequential, where `thaw eval --compare` runs it (the
harness never imports analysis); it is re-exported here for the analyses that read it.
"""

from __future__ import annotations

import math

import numpy as np

from harness.sequential import GRID, METHOD, BettingCS, Sequence, Stop, run_rounds, stop_reason

__all__ = ["GRID", "METHOD", "BettingCS", "Sequence", "Stop", "benchmark", "fixed_pairs", "run_rounds", "stop_reason"]


def fixed_pairs(delta: float, discordance: float, power: float, alpha: float = 0.05) -> int:
    """Matched pairs a fixed-size paired z-test needs for `power` at a true difference `delta`
    (a proportion) when a fraction `discordance` of pairs differ in outcome (var d = q - delta^2)."""
    from statistics import NormalDist

    z = NormalDist().inv_cdf
    return math.ceil((z(1 - alpha / 2) + z(power)) ** 2 * (discordance - delta ** 2) / delta ** 2)


def benchmark(delta: float = 0.10, base: float = 0.5, scene_sd: float = 1.0, round_pairs: int = 20,
              cap: int = 900, sims: int = 300, seed: int = 0) -> dict:
    """Sequential vs fixed-size at a true `delta`: mean pairs the sequential comparison used, its
    resolution rate by the cap, and the pairs a fixed design of that power needs. Scenes share a
    difficulty (logit offset with std `scene_sd`) that both policies face, as matched episodes do."""
    rng = np.random.default_rng(seed)
    used, resolved, discord = [], 0, []
    scenes = rng.normal(0, scene_sd, 20000)

    def rate(logit):  # the success rate over scenes of a policy with this logit
        return float(np.mean(1 / (1 + np.exp(-(logit + scenes)))))

    pa_logit, lo, hi = 0.0, -10.0, 10.0
    for _ in range(60):  # logits whose rates over scenes are base and base + delta
        pa_logit = (lo + hi) / 2
        lo, hi = (pa_logit, hi) if rate(pa_logit) < base else (lo, pa_logit)
    lo, hi = pa_logit, 10.0
    for _ in range(60):
        pb_logit = (lo + hi) / 2
        lo, hi = (pb_logit, hi) if rate(pb_logit) < base + delta else (lo, pb_logit)
    for _ in range(sims):
        s = rng.normal(0, scene_sd, cap)
        u = rng.random((2, cap))
        a = u[0] < 1 / (1 + np.exp(-(pa_logit + s)))
        b = u[1] < 1 / (1 + np.exp(-(pb_logit + s)))
        d = b.astype(int) - a.astype(int)
        discord.append(float((d != 0).mean()))
        stop = run_rounds((d[i:i + round_pairs] for i in range(0, cap, round_pairs)), cap=cap)
        used.append(stop.sequence.n)
        resolved += stop.reason == "excludes 0" and stop.sequence.low > 0
    power = resolved / sims
    effect = rate(pb_logit) - rate(pa_logit)
    q = float(np.mean(discord))
    return {"delta": effect, "mean_pairs": float(np.mean(used)), "power": power, "cap": cap, "sims": sims,
            "fixed_pairs": fixed_pairs(effect, q, min(max(power, 0.5), 0.999)),
            "fixed_pairs_80": fixed_pairs(effect, q, 0.8)}
