"""Closed-loop simulation of one scene from T_START to T_END."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from r2dist.data.synthetic.planner import Planner, agent_step
from r2dist.data.synthetic.vehicle import State, step
from r2dist.data.synthetic.world import DT, T_END, T_START, AgentState, Scene


@dataclass
class Trace:
    """Dense states every DT seconds; ``index(t)`` finds a time's row."""

    t: np.ndarray  # [N]
    ego: list[State]
    s: np.ndarray  # [N] ego arc length on its path
    agents: list[list[AgentState]]  # [N][M]
    lead_gap: np.ndarray  # [N] planner's gap to its lead vehicle, inf when none

    def index(self, t: float) -> int:
        return int(round((t - T_START) / DT))

    def ego_array(self) -> np.ndarray:
        """[N, 6]: x, y, yaw, v, a, delta."""
        return np.array([[e.x, e.y, e.yaw, e.v, e.a, e.delta] for e in self.ego])


def simulate(scene: Scene) -> Trace:
    n = int(round((T_END - T_START) / DT)) + 1
    times = T_START + DT * np.arange(n)
    x, y = scene.path.point_at(0.0)
    ego = State(x=x, y=y, yaw=scene.path.heading_at(0.0), v=scene.ego_v0, a=0.0, delta=0.0)
    agents = [AgentState(a.x0, a.y0, a.motion.v0, 0.0) for a in scene.agents]
    planner = Planner(scene)
    egos, ss, all_agents, gaps = [], [], [], []
    for i, t in enumerate(times):
        accel, steer, s = planner.command(float(t), ego, agents)
        agents = [
            AgentState(st.x, st.y, st.v, spec.motion.accel(float(t), st.v))
            for spec, st in zip(scene.agents, agents, strict=True)
        ]
        egos.append(ego)
        ss.append(s)
        gaps.append(planner.lead.gap if planner.lead is not None else np.inf)
        all_agents.append(agents)
        if i + 1 < n:
            ego = step(ego, accel, steer, DT)
            agents = [
                agent_step(spec, st, float(t), DT)
                for spec, st in zip(scene.agents, agents, strict=True)
            ]
    return Trace(t=times, ego=egos, s=np.asarray(ss), agents=all_agents, lead_gap=np.asarray(gaps))
