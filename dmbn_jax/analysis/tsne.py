"""t-SNE embeddings (scikit-learn) with a fixed seed, for latent-space figures.

Up to EXACT_MAX_POINTS points use sklearn's exact gradient (O(P^2), accurate, and much faster
than Barnes-Hut at that size); more use Barnes-Hut.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

EXACT_MAX_POINTS = 500


def effective_perplexity(num_points: int, perplexity: float) -> float:
    """The perplexity actually used: at most (P - 1) / 3 (sklearn needs perplexity < P)."""
    if num_points < 2:
        raise ValueError(f"t-SNE needs at least 2 points, got {num_points}")
    if perplexity <= 0:
        raise ValueError(f"perplexity must be > 0, got {perplexity}")
    return float(min(perplexity, max((num_points - 1) / 3.0, 1.0)))


def tsne_2d(
    x: np.ndarray, seed: int = 0, perplexity: float = 30.0, max_iter: int = 1000
) -> np.ndarray:
    """2-D t-SNE of x [P, L] -> float32 [P, 2] (PCA init, automatic learning rate, fixed seed)."""
    from sklearn.manifold import TSNE

    x = np.asarray(x, np.float64)
    if x.ndim != 2:
        raise ValueError(f"t-SNE input must be [P, L], got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("t-SNE input contains NaN or inf")
    if max_iter < 250:
        raise ValueError(f"max_iter must be >= 250 (sklearn's minimum), got {max_iter}")
    tsne = TSNE(
        n_components=2,
        perplexity=effective_perplexity(x.shape[0], perplexity),
        init="pca",
        learning_rate="auto",
        max_iter=int(max_iter),
        random_state=int(seed),
        method="exact" if x.shape[0] <= EXACT_MAX_POINTS else "barnes_hut",
    )
    return tsne.fit_transform(x).astype(np.float32)


def tsne_groups(
    groups: Mapping[str, np.ndarray], seed: int = 0, perplexity: float = 30.0, max_iter: int = 1000
) -> dict[str, np.ndarray]:
    """ONE t-SNE of the concatenated groups (so they share a map), split back per group.

    groups: name -> [P_g, L] (same L). Returns name -> float32 [P_g, 2].
    """
    if not groups:
        raise ValueError("no groups to embed")
    names = list(groups)
    arrays = [np.asarray(groups[n]) for n in names]
    dims = {a.shape[-1] for a in arrays}
    if len(dims) != 1 or any(a.ndim != 2 for a in arrays):
        raise ValueError(f"groups must all be [P_g, L] with one L, got {[a.shape for a in arrays]}")
    flat = tsne_2d(np.concatenate(arrays, axis=0), seed, perplexity, max_iter)
    out, start = {}, 0
    for n, a in zip(names, arrays, strict=True):
        out[n] = flat[start : start + a.shape[0]]
        start += a.shape[0]
    return out
