"""The feature observation of SPEC §6, in NumPy, for one auction round.

For agent ``j`` and look-ahead slot ``k`` the observation is a vector of ``NUM_FEATURES``
values scaled to about ``[0, 1]``; the layout is :data:`FEATURES` (stored in exported policy
files, so the live service computes exactly what the learner saw). The JAX simulator has an
equal implementation, tested against this one.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fleetbid.core.types import AuctionView

FEATURES: tuple[str, ...] = (
    # agent
    "agent_x",  # effective position x / (W - 1) (a layout: scaled by the nodes' bounding box)
    "agent_y",  # effective position y / (H - 1)
    "agent_ability",  # a_j / 2
    "agent_held",  # tasks held / (N + 1)
    "time",  # t / max_steps
    # task in slot k
    "task_start_x",
    "task_start_y",
    "task_end_x",
    "task_end_y",
    "task_ability",  # r_i / 2
    "task_slack",  # (deadline - t) / span, clipped to [-1, 4]; span: W + H - 2 (AuctionView.span)
    "dist_to_start",  # d(effective position, start) / span (travel time on a layout)
    "dist_start_end",  # d(start, end) / span
    "slot",  # k / max(K - 1, 1)
    # mask
    "masked",  # 1 when the slot is empty or the agent cannot serve the task
)
NUM_FEATURES = len(FEATURES)
MAX_ABILITY = 2
SLACK_CLIP = (-1.0, 4.0)


def observe(view: AuctionView) -> npt.NDArray[np.float32]:
    """``(A, K, NUM_FEATURES)`` float32 observations; empty slots have all task features 0.

    A slot the agent cannot serve keeps its task features; only its mask bit is set.
    """
    num_agents, num_slots = view.num_agents, view.num_slots
    span = float(view.span)
    capable = view.capable()
    valid = view.slot_valid[None, :] & np.ones((num_agents, 1), dtype=bool)

    obs = np.zeros((num_agents, num_slots, NUM_FEATURES), dtype=np.float32)
    pos = view.scaled_positions(view.agent_pos).astype(np.float32)
    obs[:, :, 0] = pos[:, 0][:, None]
    obs[:, :, 1] = pos[:, 1][:, None]
    obs[:, :, 2] = (view.agent_ability.astype(np.float32) / MAX_ABILITY)[:, None]
    obs[:, :, 3] = (view.agent_held.astype(np.float32) / (view.queue_capacity + 1))[:, None]
    obs[:, :, 4] = np.float32(view.t / max(view.max_steps, 1))

    start = view.scaled_positions(view.task_start).astype(np.float32)
    end = view.scaled_positions(view.task_end).astype(np.float32)
    slack = np.clip((view.task_deadline - view.t) / span, *SLACK_CLIP).astype(np.float32)
    d_start = view.distance_to_start().astype(np.float32) / span
    d_task = view.task_length().astype(np.float32) / span
    task = np.stack(
        [
            start[:, 0],
            start[:, 1],
            end[:, 0],
            end[:, 1],
            view.task_ability.astype(np.float32) / MAX_ABILITY,
            slack,
            np.zeros(num_slots, dtype=np.float32),
            d_task,
            np.arange(num_slots, dtype=np.float32) / max(num_slots - 1, 1),
        ],
        axis=-1,
    )  # (K, 9)
    obs[:, :, 5:14] = task[None, :, :]
    obs[:, :, 11] = d_start
    obs[:, :, 5:14] = np.where(valid[:, :, None], obs[:, :, 5:14], np.float32(0.0))  # no -0.0
    obs[:, :, 14] = (~capable).astype(np.float32)
    return obs
