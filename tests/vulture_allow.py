"""Names vulture (`make lint`) would call unused that an interface requires: read by vulture, never imported.

Each is a parameter a caller passes by its name or position (SB3's VecEnv.env_is_wrapped, a signal
handler's signum, click's standalone_mode), so it stays even where the body ignores it.
"""
wrapper_class  # noqa: F821, B018  (VecEnv.env_is_wrapped: agents/common_reach.py, agents/high_arrange/vecenv.py)
standalone_mode  # noqa: F821, B018  (click's main(): runtime/demo.py)
signum  # noqa: F821, B018  (signal handlers)
