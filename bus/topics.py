"""Topic names, relative to ``shoal/<run_id>/`` (one place, used by every side)."""


def robot_rx(robot_id: int) -> str:
    """Host -> robot: one bundle a tick (clock, encoders, sensor readings, radio deliveries)."""
    return f"robot/{robot_id}/rx"


def robot_tx(robot_id: int) -> str:
    """Robot -> host: one bundle a tick (motor set-points, radio broadcast, tick done)."""
    return f"robot/{robot_id}/tx"


ALL_ROBOT_TX = "robot/*/tx"


def robot_alive(robot_id: int) -> str:
    return f"alive/robot/{robot_id}"


ALL_ROBOTS_ALIVE = "alive/robot/*"
HOST_ALIVE = "alive/host"


def robot_id_of(topic: str) -> int:
    """``robot/7/tx`` or ``alive/robot/7`` -> 7; raises ValueError otherwise."""
    parts = topic.split("/")
    i = parts.index("robot")
    return int(parts[i + 1])
