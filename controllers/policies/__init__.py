"""Pretrained policies shipped with vs-env (package data, listed by :func:`controllers.learning.agent.shipped_policies`).

Each ``<name>.zip`` was written by ``vs-train`` on this repository's machine; beside it,
``<name>.train_meta.json`` holds the exact command, seed, package versions and wall time, and
``<name>.eval.csv`` the default-suite evaluations made during training (the learning curve).
"""
