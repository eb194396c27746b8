"""Moved: the single-agent Gymnasium env (a shielded partner) is :mod:`shields.single`."""

raise ImportError(
    "colav_env.single moved to shields.single (ColavSingleEnv, register_gymnasium; "
    "gymnasium id 'colav/ColavSingle-v0' is registered by `import shields`)"
)
