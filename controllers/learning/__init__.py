"""Learning's room: what a learned policy sees and does, the envs it trains on, and the agent it becomes.

One module per job (none imports torch or stable-baselines3 at import time):

=======================  =======================================================================
``policy_input``         the policy's observation vector, one env (:func:`policy_vector`) or a batch
``actions``              the policy's output as an env action: the twist, or the error-scaled twist;
                         the decision hold (``decision_every``)
``shaping``              the learner-side reward shaping (the log potential)
``curriculum``           the success-tolerance curriculum of the vector training env
``residual``             planned-ibvs split into feed-forward and feedback parts, the residual on them
``training_env``         :class:`ServoPolicyEnv`, the env as a learner sees it (one env, gymnasium)
``vector_training_env``  :class:`VectorPolicyEnv`, the same for B cameras of the native vector env (SB3)
``imitation``            behaviour cloning of planned-ibvs, then DAgger
``agent``                :class:`LearnedAgent`, a policy zip as an agent of the common protocol; the
                         zip's description member and the shipped policies
=======================  =======================================================================

The training envs and the agent call the same input and action functions, so a policy acts on
exactly what it was trained on (docs/learning.md).
"""
