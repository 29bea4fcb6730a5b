"""``python -m sb3_dbrm COMMAND ...``: the project's command-line tools, one module per command."""

import importlib
import sys

# command -> module exposing ``main(argv: list[str]) -> int``; imported only when used
COMMANDS = {
    "check-determinism": "sb3_dbrm.determinism",
    "run": "sb3_dbrm.experiments.sweep",
    "reproduce": "sb3_dbrm.experiments.reproduce",
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        print("usage: python -m sb3_dbrm {" + ",".join(COMMANDS) + "} ...", file=sys.stderr)
        if argv and argv[0] not in ("-h", "--help"):
            print(f"error: unknown command {argv[0]!r}", file=sys.stderr)
            return 2
        return 0 if argv else 2
    from sb3_dbrm.common.extras import missing_extra, missing_module_message

    # checked before anything runs: a sweep whose workers each fail on a missing module writes a folder of failures
    missing = missing_extra("experiments") if argv[0] in ("run", "reproduce") else None
    if missing is not None:
        error = ModuleNotFoundError(name=missing)
        print(f"error: {missing_module_message(error, f'python -m sb3_dbrm {argv[0]}')}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(COMMANDS[argv[0]])
    except ModuleNotFoundError as error:  # an optional extra not installed
        print(f"error: {missing_module_message(error, f'python -m sb3_dbrm {argv[0]}')}", file=sys.stderr)
        return 2
    return module.main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
