"""ProtoGE agents: goal spaces with Protoge maps, DDPG + HER, checkpoints.

Importing this package registers `ProtoGE/PushAndReach-v0` with gymnasium.
"""

from agent.envs import make_env, make_goal_env, register
from agent.goals import GoalSpace, goal_space

register()

__all__ = ["GoalSpace", "goal_space", "make_env", "make_goal_env", "register"]
