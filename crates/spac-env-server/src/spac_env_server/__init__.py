"""Serve PettingZoo environments to spac over its gRPC environment protocol.

``python -m spac_env_server serve mpe2.simple_push_v3:parallel_env --kwargs
continuous_actions=true --sides adversary_0:agent_0 --addr 127.0.0.1:50070`` serves any
``ParallelEnv`` factory; a spac rollout worker steps N of them per session
(``proto/spac/v1/env.proto``, service ``spac.v1.Environment``).
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
