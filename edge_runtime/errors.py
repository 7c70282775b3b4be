"""The user-facing exception base: the CLI prints these as one line and exits 2."""

from pathlib import Path


class ColdpickError(Exception):
    """A problem with the user's input or environment, worded so that it names what is wrong."""

    exit_code = 2


class MissingExtraError(ColdpickError):
    """A subcommand needs an optional dependency that is not installed."""

    def __init__(self, command: str, module: str, extra: str = "export"):
        super().__init__(
            f"`coldpick {command}` needs {module}, which is not installed; "
            f"install it with: pip install 'coldpick[{extra}]'"
        )


def require(module: str, command: str, extra: str = "export"):
    """Import an optional dependency, or raise MissingExtraError naming the extra to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module.split(".")[0]:
            raise
        raise MissingExtraError(command, module, extra) from None


# sysexits(3) EX_CONFIG. The systemd unit names it in RestartPreventExitStatus=, so a bad
# config stops the service once instead of restart-looping; keep the two in step.
EX_CONFIG = 78


class ConfigError(ColdpickError):
    """The config file (or a command-line override of it) is invalid: the message names the section and key."""

    exit_code = EX_CONFIG


def read_text(path: str | Path, what: str, error: type[ColdpickError] = ColdpickError) -> str:
    """The text of a file the user named; `error` naming `what` and the path when it cannot be read or is not
    text (a PNG given as a config: "not a text file", not a UnicodeDecodeError from deep inside)."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"cannot read {what} {path}: not a text file (byte {exc.start} is not UTF-8)") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None
