"""ACT's temporal ensemble: what each frame's action averages, and that agreeing chunks pass through it."""

from __future__ import annotations

import numpy as np
import pytest

from transdex.evaluation.replay import DemonstrationReplay
from transdex.policy_api import ActionChunk
from transdex.temporal_ensemble import TemporalEnsemble

HORIZON = 4


class FrameNumbers:
    """A stepped policy whose chunk from frame f predicts f for every action: which chunk a value came from
    can be read back from the ensemble's output."""

    action_steps = 1

    def __init__(self) -> None:
        self.seed, self.frame_index = 0, -1

    def reset(self) -> None:
        self.frame_index = -1

    def step(self, frame: dict) -> ActionChunk:
        self.frame_index += 1
        action = np.full((HORIZON, 22), self.frame_index, np.float32)
        return ActionChunk(action[:, :6], action[:, 6:], action, self.frame_index)


@pytest.mark.parametrize("coefficient", [0.0, 0.5, -0.5])
def test_each_frame_averages_the_chunks_covering_it_oldest_first(coefficient: float):
    ensemble = TemporalEnsemble(FrameNumbers(), coefficient)
    for now in range(9):
        chunk = ensemble.step({})
        for j in range(HORIZON):  # frame now + j is covered by the chunks of frames now + j - 3 .. now
            made = np.arange(max(0, now + j - HORIZON + 1), now + 1)
            weights = np.exp(-coefficient * np.arange(len(made)))
            np.testing.assert_allclose(chunk.action[j], weights @ made / weights.sum(), rtol=1e-6)
        np.testing.assert_array_equal(chunk.action, np.concatenate([chunk.arm_action, chunk.hand_action], 1))
        assert chunk.frame_index == now and len(ensemble.chunks) == min(now + 1, HORIZON)
    ensemble.reset()
    assert ensemble.step({}).action.max() == 0  # a new episode forgets the last one's chunks


def test_arm_only_runs_the_hand_chunk_by_chunk():
    ensemble = TemporalEnsemble(FrameNumbers(), 0.0, arm_only=True)
    for now in range(9):
        chunk = ensemble.step({})
        made = np.arange(max(0, now - HORIZON + 1), now + 1)
        np.testing.assert_allclose(chunk.arm_action[0], made.mean(), rtol=1e-6)  # averaged
        hand_from = now - now % HORIZON  # the chunk of the last frame that is a multiple of the horizon
        for j in range(HORIZON):
            expected = hand_from if now % HORIZON + j < HORIZON else now  # past its end: the newest chunk's
            np.testing.assert_array_equal(chunk.hand_action[j], expected)
        np.testing.assert_array_equal(chunk.action[:, 6:], chunk.hand_action)


def test_the_hand_is_weighted_with_its_own_coefficient():
    arm_k, hand_k = -0.5, 0.2
    ensemble = TemporalEnsemble(FrameNumbers(), arm_k, hand_coefficient=hand_k)
    for now in range(9):
        chunk = ensemble.step({})
        for j in range(HORIZON):
            made = np.arange(max(0, now + j - HORIZON + 1), now + 1)
            for values, k in ((chunk.arm_action[j], arm_k), (chunk.hand_action[j], hand_k)):
                weights = np.exp(-k * np.arange(len(made)))
                np.testing.assert_allclose(values, weights @ made / weights.sum(), rtol=1e-6)
    assert chunk.arm_action[0, 0] > chunk.hand_action[0, 0]  # the arm nearer the newest chunk, the hand older
    with pytest.raises(ValueError, match="no hand coefficient"):
        TemporalEnsemble(FrameNumbers(), 0.0, arm_only=True, hand_coefficient=0.2)


def test_agreeing_chunks_are_executed_unchanged():
    """A demonstration's replay predicts the same action for a frame from every chunk: the ensemble gives it
    back as it is, at every frame."""
    t = np.arange(30) * 0.1
    actions = np.stack([np.sin(t + k) for k in range(22)], axis=1).astype(np.float32)
    plain = DemonstrationReplay(t, actions, 0.1)
    plain.action_steps = 1
    ensembled = DemonstrationReplay(t, actions, 0.1)
    ensembled.action_steps = 1
    ensemble = TemporalEnsemble(ensembled, 0.01)
    ensemble.seed = 5
    assert ensembled.seed == 5  # the closed loop sets the episode's seed on what it steps
    for _ in range(30):
        np.testing.assert_allclose(ensemble.step({}).action, plain.step({}).action, atol=1e-6)


def test_a_policy_replanning_less_often_is_refused():
    with pytest.raises(ValueError, match="action_steps 8"):
        TemporalEnsemble(DemonstrationReplay(np.arange(3.0), np.zeros((3, 22), np.float32), 0.1), 0.01)
