"""Generated stubs of the proto package `uav_env` (see uav_env/_proto/__init__.py)."""
