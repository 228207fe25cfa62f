"""Package hygiene: heavy frameworks are imported only by their own adapter modules."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_core_and_gym_import_no_heavy_framework():
    code = (
        "import sys, uav_env, uav_env.gym, uav_env.render\n"
        "heavy = {'torch', 'torchrl', 'tensordict', 'stable_baselines3', 'pettingzoo', "
        "'matplotlib'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_public_api():
    import uav_env

    for name in uav_env.__all__:
        assert hasattr(uav_env, name), name
    assert issubclass(uav_env.NotFound, uav_env.UavEnvError)
