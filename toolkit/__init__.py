"""Bimanual grasps of bulky objects with two anthropomorphic hands.

Python API mirroring the CLI::

    from toolkit import run_query, resolve_pipeline
    result = run_query("rugbyball", resolve_pipeline({"sampler": {"name": "random"}}), seed=3, stages="ik")
    print(result)                              # one line: success, quality, IK error, time
    print(result.to_json()["grasp"]["quality"])

``stages`` defaults to ``execute`` (every stage, physics included), as ``toolkit grasp`` does.
``toolkit.show(result)`` shows a result in the web viewer (embedded in a notebook).
"""

from .errors import ConfigError, InputError, ToolkitError

__version__ = "0.1.0"


def __getattr__(name):  # lazy: `import toolkit` stays cheap for the CLI
    if name == "run_query":
        from .query import run_query

        return run_query
    if name == "Session":
        from .stages import Session

        return Session
    if name in ("resolve_pipeline", "Pipeline"):
        from . import pipeline

        return getattr(pipeline, name)
    if name in ("load_object",):
        from . import objects

        return objects.load_object
    if name == "show":
        from .viewer import show

        return show
    raise AttributeError(name)


def __dir__():
    return sorted(set(globals()) | set(__all__))


__all__ = ["ConfigError", "InputError", "ToolkitError", "run_query", "resolve_pipeline", "Pipeline", "Session", "load_object",
           "show"]
