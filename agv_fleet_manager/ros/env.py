"""The environment child processes need to run our nodes (no rclpy import here).

Mirrors ``scripts/ros_env.sh``: with the ROS 2 Jazzy PyPI wheels in this venv and
``agv_fleet_msgs`` built into ``<repo>/install`` by ``scripts/build_msgs.sh``, a child needs
the wheels' and our libraries on ``LD_LIBRARY_PATH`` (then ``_ROS_WHEELS_BOOTSTRAP_COMPLETE=1``
spares it the wheels' ``.pth`` re-exec), the message package on ``PYTHONPATH`` and
``AMENT_PREFIX_PATH``, Fast DDS, and loopback-only discovery. On a sourced ROS install the
environment is already right and is only given ``ROS_DOMAIN_ID`` and loopback discovery.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

IMPORT_CHECK = "import rclpy, agv_fleet_msgs.msg, diagnostic_msgs.msg, rosgraph_msgs.msg"


def _prepend(env: dict, var: str, value: str) -> None:
    rest = [p for p in env.get(var, "").split(os.pathsep) if p and p != value]
    env[var] = os.pathsep.join([value, *rest])


def msgs_install_dir(env: Mapping[str, str] | None = None) -> Path:
    env = os.environ if env is None else env
    return Path(env.get("MSGS_INSTALL_DIR") or REPO / "install")


def ros_environment(domain_id: int | None = None, base: Mapping[str, str] | None = None
                    ) -> dict[str, str]:
    """Environment for a child process that runs our nodes.

    Args:
        domain_id: ``ROS_DOMAIN_ID`` to set (None: keep the base's).
        base: starting environment (default ``os.environ``).
    """
    env = dict(os.environ if base is None else base)
    venv = Path(sys.prefix)
    pyver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = venv / "lib" / pyver / "site-packages"
    install = msgs_install_dir(env)
    if (install / "share/agv_fleet_msgs/package.xml").exists() and (site / "rclpy").is_dir():
        if (venv / "lib").is_dir():
            _prepend(env, "LD_LIBRARY_PATH", str(venv / "lib"))
        for d in sorted(site.glob("ros_*.libs")):
            _prepend(env, "LD_LIBRARY_PATH", str(d))
        _prepend(env, "LD_LIBRARY_PATH", str(install / "lib"))
        env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"
        _prepend(env, "AMENT_PREFIX_PATH", str(venv))
        _prepend(env, "AMENT_PREFIX_PATH", str(install))
        _prepend(env, "PYTHONPATH", str(install / "lib" / pyver / "site-packages"))
        _prepend(env, "PATH", str(venv / "bin"))
        env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
        fast = REPO / "scripts/fastdds_loopback.xml"
        cyc = REPO / "scripts/cyclonedds_loopback.xml"
        if fast.exists():
            env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(fast))
        if cyc.exists():
            env.setdefault("CYCLONEDDS_URI", f"file://{cyc}")
        env.update(ROS_VERSION="2", ROS_PYTHON_VERSION="3", ROS_DISTRO="jazzy")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain_id is not None:
        if not 0 <= int(domain_id) <= 232:
            raise ValueError(f"ROS_DOMAIN_ID must be in 0..232, got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def ros_import_problem(env: Mapping[str, str], timeout_s: float = 60.0) -> str:
    """Why a child with ``env`` cannot import rclpy and our messages ('' when it can)."""
    try:
        r = subprocess.run([sys.executable, "-c", IMPORT_CHECK], env=dict(env),
                           capture_output=True, text=True, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot run {sys.executable}: {exc}"
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["?"]
        return (f"rclpy/agv_fleet_msgs not importable ({tail[0]}); install "
                "requirements/ros-jazzy.txt into the venv and run scripts/build_msgs.sh")
    return ""


def node_command(module: str, *ros_args: str) -> list[str]:
    """``python -m agv_fleet_manager.ros.<module> --ros-args ...`` with this interpreter."""
    cmd = [sys.executable, "-m", f"agv_fleet_manager.ros.{module}"]
    if ros_args:
        cmd += ["--ros-args", *ros_args]
    return cmd


def params_file(name: str) -> Path | None:
    """A shipped ``config/params/<name>.yaml`` (source tree or ROS share directory)."""
    for root in (REPO / "config/params",
                 Path(sys.prefix) / "share/agv_fleet_manager/config/params"):
        f = root / f"{name}.yaml"
        if f.exists():
            return f
    return None
