"""How well the learned skill space aligns embodiments, measured against ground-truth sub-tasks.

- NMI between prototype ids and sub-task labels: do prototypes mean sub-tasks?
- Distribution similarity per sub-task: do human and robot frames of the same sub-task use the
  same prototypes (1 - Jensen-Shannon distance, log base 2: 1 = identical histograms, 0 = disjoint)?
- Cross-embodiment retrieval: does a human frame's nearest robot frame (cosine on z) do the same
  sub-task? Reported beside its chance level; and with the query's own episode left out of the
  references (retrieval_other_episodes). In the simulated kitchen every sphere video is a
  re-render of a robot episode, so plain retrieval can succeed by finding the same moment of the
  same episode; on other episodes it must find the same sub-task done in another order.
- Twin rank: where a frame's twin exists in the other embodiment (the same episode and source
  frame, as in those re-renders), the twin's rank among all the other embodiment's frames by
  cosine on z, as a fraction of them (0: the nearest; ~0.5 when z ignores what the frame shows).

Labels are integers; a negative label marks a frame without a known sub-task and is left out.
"""

from __future__ import annotations

import numpy as np


def unit_rows(z: np.ndarray) -> np.ndarray:
    """Each row (last axis) scaled to unit length (zero rows stay zero): the geometry the prototypes score."""
    return z / np.linalg.norm(z, axis=-1, keepdims=True).clip(1e-12)


def _entropy(counts: np.ndarray) -> float:
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum())


def normalized_mutual_information(a: np.ndarray, b: np.ndarray) -> float:
    """MI(a; b) / mean(H(a), H(b)): 1 when one labelling is a relabelling of the other, ~0 when independent."""
    _, a_ids = np.unique(a, return_inverse=True)
    _, b_ids = np.unique(b, return_inverse=True)
    joint = np.zeros((a_ids.max() + 1, b_ids.max() + 1))
    np.add.at(joint, (a_ids, b_ids), 1)
    h_a, h_b = _entropy(joint.sum(1)), _entropy(joint.sum(0))
    if h_a + h_b == 0:  # both constant: trivially the same partition
        return 1.0
    mutual = h_a + h_b - _entropy(joint.ravel())
    return float(max(mutual, 0.0) / ((h_a + h_b) / 2))


def distribution_similarity(p: np.ndarray, q: np.ndarray) -> float:
    """1 - Jensen-Shannon distance (log base 2) between two histograms, in [0, 1]."""
    p = np.asarray(p, dtype=float) / np.sum(p)
    q = np.asarray(q, dtype=float) / np.sum(q)
    m = (p + q) / 2

    def kl_to_m(x: np.ndarray) -> float:
        nonzero = x > 0
        return float((x[nonzero] * np.log2(x[nonzero] / m[nonzero])).sum())

    divergence = (kl_to_m(p) + kl_to_m(q)) / 2
    return float(1.0 - np.sqrt(max(divergence, 0.0)))


def _cosine_blocks(z_query: np.ndarray, z_ref: np.ndarray, block: int):
    """(rows, cosine similarities of those queries to every reference), `block` queries at a time:
    the whole matrix would not fit in memory for the kitchen's frames."""
    query, ref = unit_rows(z_query), unit_rows(z_ref)
    for start in range(0, len(query), block):
        yield slice(start, start + block), query[start : start + block] @ ref.T


def retrieval_top1(
    z_query: np.ndarray,
    labels_query: np.ndarray,
    z_ref: np.ndarray,
    labels_ref: np.ndarray,
    groups_query: np.ndarray | None = None,
    groups_ref: np.ndarray | None = None,
    block: int = 1024,
) -> float:
    """Share of queries whose cosine nearest neighbour among the references has the same label.

    With groups (e.g. episode ids), a reference in the query's own group is never its neighbour;
    a query with no reference outside its group counts as a miss.
    """
    nearest = []
    for rows, similarity in _cosine_blocks(z_query, z_ref, block):
        if groups_query is not None:
            similarity[groups_query[rows, None] == groups_ref[None, :]] = -np.inf
        nearest.append(similarity.argmax(1))
        nearest[-1][np.isneginf(similarity.max(1))] = -1
    nearest = np.concatenate(nearest)
    return float(np.mean((labels_ref[nearest] == labels_query) & (nearest >= 0)))


def twin_rank(z_query: np.ndarray, z_ref: np.ndarray, twin: np.ndarray, block: int = 1024) -> tuple[float, float]:
    """(median rank, share ranked first) of each query's twin among all references by cosine, the
    rank as a fraction of the references (0: nearest). twin: the twin's reference row, -1 for none."""
    has_twin = np.flatnonzero(twin >= 0)
    ranks = []
    for rows, similarity in _cosine_blocks(z_query[has_twin], z_ref, block):
        own = similarity[np.arange(len(similarity)), twin[has_twin[rows]]]
        ranks.append((similarity > own[:, None]).sum(1))
    ranks = np.concatenate(ranks) if ranks else np.zeros(0)
    return float(np.median(ranks) / len(z_ref)), float(np.mean(ranks == 0))


def twin_rows(episodes_query: np.ndarray, frames_query: np.ndarray, episodes_ref: np.ndarray,
              frames_ref: np.ndarray) -> np.ndarray:
    """For each query, the reference row with the same (episode, frame), or -1."""
    ref_keys = {key: row for row, key in enumerate(zip(episodes_ref.tolist(), frames_ref.tolist(), strict=True))}
    query_keys = zip(episodes_query.tolist(), frames_query.tolist(), strict=True)
    return np.array([ref_keys.get(key, -1) for key in query_keys], np.int64)


def retrieval_chance(labels_query: np.ndarray, labels_ref: np.ndarray) -> float:
    """Top-1 of a random reference: sum over labels of p_query(label) * p_ref(label)."""
    labels = np.union1d(labels_query, labels_ref)
    p_query = np.array([np.mean(labels_query == label) for label in labels])
    p_ref = np.array([np.mean(labels_ref == label) for label in labels])
    return float(p_query @ p_ref)


def alignment_metrics(
    prototype_ids: np.ndarray,
    z: np.ndarray,
    labels: np.ndarray,
    embodiment: np.ndarray,
    episodes: np.ndarray | None = None,
    frames: np.ndarray | None = None,
) -> dict[str, float]:
    """All metrics for per-frame prototype ids (N,), z (N, D), sub-task labels (N,), embodiment
    names (N,), and optionally episode ids (N,) and source frame numbers (N,).

    Exactly two embodiments are expected. Keys: nmi, nmi/<embodiment>, distribution_similarity
    (mean over sub-tasks both embodiments show), distribution_similarity/<label>,
    retrieval/<a>_to_<b> and retrieval_chance/<a>_to_<b> in both directions, shared_prototypes
    (share of the prototypes in use that both embodiments use). With episodes:
    retrieval_other_episodes/<a>_to_<b>; with frames too, where frames have twins:
    twin_rank/<a>_to_<b> and twin_top1/<a>_to_<b>. A metric needing labels that an embodiment
    lacks (unlabelled videos) is left out; `skipped_label_metrics` says which and why.
    """
    prototype_ids, labels, embodiment = np.asarray(prototype_ids), np.asarray(labels), np.asarray(embodiment)
    names = list(np.unique(embodiment))
    if len(names) != 2:
        raise ValueError(f"alignment needs exactly two embodiments, got {names}")
    known = labels >= 0
    side = {name: embodiment == name for name in names}
    used = [set(np.unique(prototype_ids[side[name]])) for name in names]
    metrics = {"shared_prototypes": len(used[0] & used[1]) / max(len(used[0] | used[1]), 1)}
    if known.any():
        metrics["nmi"] = normalized_mutual_information(prototype_ids[known], labels[known])
    for name in names:
        rows = known & side[name]
        if rows.any():
            metrics[f"nmi/{name}"] = normalized_mutual_information(prototype_ids[rows], labels[rows])

    episodes = None if episodes is None else np.asarray(episodes)
    if episodes is not None and frames is not None:
        frames = np.asarray(frames)
        for a, b in (names, names[::-1]):
            twin = twin_rows(episodes[side[a]], frames[side[a]], episodes[side[b]], frames[side[b]])
            if (twin >= 0).any():
                median, first_share = twin_rank(z[side[a]], z[side[b]], twin)
                metrics[f"twin_rank/{a}_to_{b}"], metrics[f"twin_top1/{a}_to_{b}"] = median, first_share

    first, second = (side[name] & known for name in names)
    if not (first.any() and second.any()):
        return metrics
    bins = prototype_ids.max() + 1
    similarities = []
    for label in np.intersect1d(labels[first], labels[second]):
        of_label = labels == label
        histograms = [
            np.bincount(prototype_ids[rows & of_label], minlength=bins) for rows in (first, second)
        ]
        similarities.append(distribution_similarity(*histograms))
        metrics[f"distribution_similarity/{label}"] = similarities[-1]
    metrics["distribution_similarity"] = float(np.mean(similarities)) if similarities else float("nan")

    for (a, query), (b, ref) in [
        ((names[0], first), (names[1], second)),
        ((names[1], second), (names[0], first)),
    ]:
        metrics[f"retrieval/{a}_to_{b}"] = retrieval_top1(z[query], labels[query], z[ref], labels[ref])
        metrics[f"retrieval_chance/{a}_to_{b}"] = retrieval_chance(labels[query], labels[ref])
        if episodes is not None:
            metrics[f"retrieval_other_episodes/{a}_to_{b}"] = retrieval_top1(
                z[query], labels[query], z[ref], labels[ref], episodes[query], episodes[ref])
    return metrics


def skipped_label_metrics(labels: np.ndarray, embodiment: np.ndarray) -> dict[str, str]:
    """The label metrics `alignment_metrics` cannot compute on these frames, each with the reason."""
    labels, embodiment = np.asarray(labels), np.asarray(embodiment)
    unlabelled = [name for name in np.unique(embodiment) if not (labels[embodiment == name] >= 0).any()]
    skipped = {}
    for name in unlabelled:
        skipped[f"nmi/{name}"] = f"no {name} frame has a known sub-task"
    if unlabelled:
        reason = f"needs sub-task labels on both embodiments; {', '.join(unlabelled)} has none"
        skipped |= {"distribution_similarity": reason, "retrieval": reason}
    if len(unlabelled) == len(np.unique(embodiment)):
        skipped["nmi"] = "no frame has a known sub-task"
    return skipped
