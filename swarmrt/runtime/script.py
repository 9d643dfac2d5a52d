"""Controller scripts: one Python file, loaded as a separate module instance per robot.

A script defines any of init(robot), step(robot), reset(robot), destroy(robot);
step is required. reset runs when a driver starts its robots over (`LockstepSim.reset()`
after a run); a live robot process runs once and never resets. Each robot executes the compiled file into a fresh module, so
module globals are per robot, as each Buzz VM has its own.
"""

from __future__ import annotations

import hashlib
import types
from dataclasses import dataclass
from pathlib import Path

HOOKS = ("init", "step", "reset", "destroy")


class ScriptError(Exception):
    """The script cannot be used; the message names the file."""


@dataclass(frozen=True)
class Script:
    path: Path
    code: types.CodeType
    sha256: str = ""  # of the source, when loaded from it: processes of one run compare it

    @classmethod
    def load(cls, path: str | Path) -> Script:
        """Read and compile the script, and check once that it defines step()."""
        path = Path(path)
        try:
            source = path.read_text()
        except FileNotFoundError:
            raise ScriptError(f"{path}: script not found") from None
        except (IsADirectoryError, UnicodeDecodeError) as error:
            raise ScriptError(f"{path}: cannot read script: {error}") from None
        try:
            code = compile(source, str(path), "exec")
        except SyntaxError as error:
            raise ScriptError(f"{path}:{error.lineno}: syntax error: {error.msg}") from None
        script = cls(path.resolve(), code, hashlib.sha256(source.encode()).hexdigest())
        probe = script.instantiate(-1)
        if not hasattr(probe, "step"):
            raise ScriptError(f"{path}: the script defines no step(robot) function")
        if not callable(step := probe.step):
            raise ScriptError(f"{path}: the script defines `step`, but as {type(step).__name__} {step!r:.40}, not a function step(robot)")
        return script

    def instantiate(self, robot_id: int) -> types.ModuleType:
        """A fresh module holding this robot's copy of the script's globals."""
        module = types.ModuleType(f"swarmrt_script_{self.path.stem}_{robot_id}")
        module.__file__ = str(self.path)
        try:
            exec(self.code, module.__dict__)
        except Exception as error:
            # The path as the user gave it (Script.load compiles under that name), as every other script error says it.
            raise ScriptError(f"{self.code.co_filename}: loading the script raised {type(error).__name__}: {error}") from error
        return module
