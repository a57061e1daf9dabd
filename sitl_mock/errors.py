"""Named exceptions of sitl_mock. Only the CLI turns them into exit codes."""


class SimError(Exception):
    """Base class of every error sitl_mock raises on purpose."""


class ScenarioError(SimError):
    """A scenario file or mapping is invalid.

    ``key`` is the dotted path of the offending key (``faults[1].factor``), ``problem``
    says what is allowed, ``source`` names the file (or ``<dict>``).
    """

    def __init__(self, key: str, problem: str, source: str = "<dict>") -> None:
        self.key = key
        self.problem = problem
        self.source = source
        super().__init__(f"{source}: {key}: {problem}")


class ConnectionStringError(SimError):
    """A connection string such as ``udpin:0.0.0.0:14550`` could not be understood."""

    def __init__(self, text: str, problem: str) -> None:
        self.text = text
        self.problem = problem
        super().__init__(f"bad connection string {text!r}: {problem}")
