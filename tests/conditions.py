"""Condition waits and the isolated ROS domain shared by the graph tests (not a test module)."""

import os
import time


def wait_for(condition, timeout_s: float = 60.0, what: str = "condition") -> None:
    """Poll ``condition()`` until true; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout_s:g} s waiting for {what}"
        time.sleep(0.05)


def domain_env(domain: int):
    """Generator for a module fixture: ROS_DOMAIN_ID set to ``domain`` while the module runs."""
    old = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    yield
    if old is None:
        os.environ.pop("ROS_DOMAIN_ID", None)
    else:
        os.environ["ROS_DOMAIN_ID"] = old
