"""hec-gym: Python actors and clients for hec (Hierarchical Episodic Control).

- :mod:`hec_gym.actor`: the actor loop (any Gymnasium environment, pushing over gRPC).
- :mod:`hec_gym.policy` and :mod:`hec_gym.nets`: the learner's nets and acting rules in numpy.
- :mod:`hec_gym.client`: memory queries, the chunk sender, the parameter subscription.
- :mod:`hec_gym.envs`: flattening, action conversion, and our MuJoCo Ant tasks.
- :mod:`hec_gym.cli`: the ``hec-gym`` command.
"""

__version__ = "0.1.0"
