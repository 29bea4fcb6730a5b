"""Which optional extra of the package brings a module, for a one-line error where one is missing."""

# top-level module -> the extra of ``pip install 'sb3-dbrm[EXTRA]'`` that installs it
EXTRAS = {
    "pandas": "experiments",
    "matplotlib": "experiments",
    "scipy": "experiments",
    "statsmodels": "experiments",
    "tbparse": "experiments",
    "rich": "experiments",
    "yaml": "experiments",
    "ray": "ray",
    "seaborn": "zoo",
}


def missing_module_message(error: ModuleNotFoundError, what: str) -> str:
    """
    One line naming the missing module and what installs it.

    :param error: the import error
    :param what: what needed it (a command)
    :return: the message
    """
    module = (error.name or "").partition(".")[0]
    if module in EXTRAS:
        return f"{what} needs {module}, from the {EXTRAS[module]!r} extra: pip install 'sb3-dbrm[{EXTRAS[module]}]'"
    return f"{what} needs the module {module!r}, which is not installed: pip install {module}"


def missing_extra(extra: str) -> str | None:
    """
    The first module of an extra that is not installed, or ``None``.

    :param extra: ``experiments``, ``ray`` or ``zoo``
    :return: the module's name
    """
    import importlib.util

    return next(
        (module for module, owner in EXTRAS.items() if owner == extra and importlib.util.find_spec(module) is None), None
    )
