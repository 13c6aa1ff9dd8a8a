"""Which frames each policy training sample reads (a pure index table), the episode split, and the order in
which a run reads its rows (``batch_positions``, ``rows_at``: pretraining's corpus rows and a policy's samples).

diffusion_policy's sampler, as pure functions. A sample is centred on a *current* frame t of one episode:
its observations are the ``obs_T`` frames ending at t, its targets the ``horizon`` frames starting at
``t - action_offset`` (TransDex: 0, targets from t on; DP3 family: ``obs_T - 1``, targets from the first
observed frame on). Frames before the episode's first or after its last are padded by repeating that frame;
``pad_before`` / ``pad_after`` bound how many padded frames a sample may have at each end (diffusion_policy:
``obs_T - 1`` and ``pred_T - 1``). The table is computed once; nothing here holds state or draws from a
global generator.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from formats.errors import ConfigError


def window_offsets(obs_T: int, horizon: int, action_offset: int) -> npt.NDArray[np.int64]:
    """(obs_T + horizon,) frame offsets from the current frame: observations, then targets."""
    return np.concatenate([np.arange(-(obs_T - 1), 1), np.arange(horizon) - action_offset]).astype(np.int64)


def sequence_indices(
    episode_ends: npt.ArrayLike,
    obs_T: int,
    horizon: int,
    action_offset: int,
    pad_before: int,
    pad_after: int,
    episode_mask: npt.ArrayLike | None = None,
) -> npt.NDArray[np.int64]:
    """Frame indices (N, obs_T + horizon) int64 of every sample: obs_T observation frames, then horizon targets.

    ``episode_ends``: cumulative exclusive ends (the dataset's ``meta/episode_ends``); indices are global frame
    indices into the ``data/*`` arrays, already clipped into the sample's episode (edge padding). The current
    frame of row i is column ``obs_T - 1``; it is always a real frame. Rows are in episode then time order;
    ``episode_mask`` (num_episodes,) bool keeps only the episodes marked True.
    """
    if obs_T < 1 or horizon < 1:
        raise ConfigError("obs_T", f"obs_T {obs_T} and horizon {horizon}, expected both >= 1")
    if not 0 <= action_offset < horizon:
        raise ConfigError("action_offset", f"{action_offset}, expected in [0, horizon={horizon})")
    if pad_before < 0 or pad_after < 0:
        raise ConfigError(
            "pad_before", f"pad_before {pad_before} and pad_after {pad_after}, expected both >= 0"
        )
    ends = np.asarray(episode_ends, dtype=np.int64)
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    keep = np.ones(len(ends), dtype=bool) if episode_mask is None else np.asarray(episode_mask, dtype=bool)
    offsets = window_offsets(obs_T, horizon, action_offset)
    first, last = int(offsets.min()), int(offsets.max())  # the sample's span around t
    rows = []
    for start, end, kept in zip(starts, ends, keep):
        if not kept:
            continue
        low = max(int(start), int(start) - pad_before - first)  # at most pad_before frames before the start
        high = min(int(end) - 1, int(end) - 1 + pad_after - last)  # at most pad_after frames after the end
        if high < low:
            continue
        current = np.arange(low, high + 1, dtype=np.int64)
        rows.append(np.clip(current[:, None] + offsets, start, end - 1))
    return np.concatenate(rows) if rows else np.empty((0, len(offsets)), dtype=np.int64)


def episode_of(episode_ends: npt.ArrayLike, frames: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Episode index of each global frame index (same shape as ``frames``)."""
    return np.searchsorted(np.asarray(episode_ends, dtype=np.int64), np.asarray(frames), side="right").astype(
        np.int64
    )


# Which of a run's episodes an evaluation reads: those train_val_split held out, those it trained on, or every one.
EPISODE_SPLITS = ("val", "train", "all")


def train_val_split(num_episodes: int, val_ratio: float, seed: int) -> npt.NDArray[np.bool_]:
    """Validation mask (num_episodes,) bool: round(n x val_ratio) episodes, at least 1 and at most n - 1.

    As diffusion_policy's ``get_val_mask``: none with ``val_ratio`` 0 or a single episode. Drawn from its own
    ``np.random.default_rng(seed)``, so the same (n, ratio, seed) always holds out the same episodes.
    """
    if not 0 <= val_ratio < 1:
        raise ConfigError("val_ratio", f"{val_ratio}, expected in [0, 1)")
    mask = np.zeros(num_episodes, dtype=bool)
    if val_ratio == 0 or num_episodes < 2:
        return mask
    num_val = min(max(1, round(num_episodes * val_ratio)), num_episodes - 1)
    mask[np.random.default_rng(seed).choice(num_episodes, size=num_val, replace=False)] = True
    return mask


def epoch_permutation(num: int, seed: int, epoch: int) -> npt.NDArray[np.int64]:
    """The order of ``num`` training rows in ``epoch``: its own generator from SeedSequence([seed, epoch])."""
    return np.random.default_rng(np.random.SeedSequence([seed, epoch])).permutation(num)


def batch_positions(step: int, batch_size: int, rank: int, world_size: int) -> npt.NDArray[np.int64]:
    """Global positions (batch_size,) read by ``rank`` at ``step``: rank r takes the r-th slice of the global batch."""
    first = (step * world_size + rank) * batch_size
    return np.arange(first, first + batch_size, dtype=np.int64)


def rows_at(
    positions: npt.NDArray[np.int64], train_rows: npt.NDArray[np.int64], seed: int
) -> npt.NDArray[np.int64]:
    """Rows (of a corpus, or sample indices) at global ``positions`` of the endless sequence of shuffled epochs."""
    epochs, offsets = np.divmod(positions, len(train_rows))
    out = np.empty(len(positions), dtype=np.int64)
    for epoch in np.unique(epochs):
        where = epochs == epoch
        out[where] = train_rows[epoch_permutation(len(train_rows), seed, int(epoch))[offsets[where]]]
    return out
