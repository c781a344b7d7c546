"""Option tables: every command-line option declared once, and the commands generated from them.

An :class:`Option` is one row of a table: the field it sets, its flag, its default (a value in
the field's unit), the unit, a help sentence, and the parser from text. An :class:`OptionTable`
holds the rows of one concept (the plant's options, the session's). :func:`with_options` adds
a table's rows to a typer command as ordinary options and hands the command the parsed values
as one dict; :meth:`OptionTable.argv` writes values back as flags that parse to the same values.
Every command that offers an option is generated from its one row, so two commands cannot
disagree on its name, default or meaning (``tests/test_options.py`` walks the tables against
the commands).

A parser raises ValueError with a message that names the bad text; typer reports it as a
usage error, and :func:`run_cli` prints every usage error as one line with exit code 2.

The tables are plain data: typer is imported only by the functions that build or run commands.
"""

from __future__ import annotations

import functools
import inspect
import math
import sys
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence

Parser = Callable[[str], Any]


class UsageError(ValueError):
    """A bad command-line value: printed as one line, exit code 2."""


# ----------------------------------------------------------------------------- parsers
def number(what: str, *, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False, allow_inf: bool = False) -> Parser:
    """A parser of finite floats in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``; ``inf`` only with ``allow_inf``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{text!r} is not a number") from None
        if math.isnan(value) or (math.isinf(value) and not allow_inf) or value < lo or (lo_open and value == lo) or value > hi:
            lower = "(" if lo_open else "["
            raise ValueError(f"{text!r} is not {what} in {lower}{lo:g}, {hi:g}]")
        return value

    return parse


probability = number("a probability", lo=0.0, hi=1.0)


def integer(what: str, *, lo: int | None = None, hi: int | None = None) -> Parser:
    """A parser of integers in ``[lo, hi]``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"{text!r} is not an integer") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ValueError(f"{text!r} is not {what} in [{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]")
        return value

    return parse


port = integer("a TCP port", lo=1, hi=65535)


def choice(values: Sequence[str]) -> Parser:
    """A parser accepting exactly one of ``values``."""

    def parse(text: str) -> str:
        if text not in values:
            raise ValueError(f"{text!r} is not one of {', '.join(values)}")
        return text

    return parse


def floats(what: str, count: int) -> Parser:
    """A parser of ``count`` comma-separated finite numbers, as a tuple."""

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            values = ()
        if len(values) != count or not all(math.isfinite(v) for v in values):
            raise ValueError(f"{text!r} is not {what} ({count} finite numbers, comma-separated)")
        return values

    return parse


def text_of(value: Any) -> str:
    """A value written as a command line reads it back exactly (``repr`` of floats, commas between items)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (tuple, list)):
        return ",".join(text_of(v) for v in value)
    return str(value)


# ----------------------------------------------------------------------------- the table
@dataclass(frozen=True)
class Option:
    """One command-line option.

    Parameters
    ----------
    name : str
        The field it sets: the keyword the command receives and the key of the table's values.
    flag : str
        ``--name``; a boolean is ``--on/--off``.
    default : any
        The default value, in ``unit`` (None: unset).
    help : str
        One or two sentences, read in ``--help``.
    unit : str
        The unit of the value (``s``, ``Hz``, ``rad/s``, ``m``; empty for none).
    parse : callable
        Text to value; raises ValueError naming the text. Unused for booleans.
    text : callable
        Value to text that ``parse`` reads back exactly (what :meth:`OptionTable.argv` writes).
    show : callable or None
        The default as ``--help`` shows it (default: ``text``); ``parse(show(default))`` must
        give ``default`` back exactly, since it is what the command parses when the flag is absent.
    metavar : str
        The placeholder in ``--help`` (``DURATION``, ``P``, ``HZ``).
    panel : str or None
        The ``--help`` section.
    aliases : tuple of str
        More declarations: other names (``--fifo``) or secondary names of a boolean (``/--no-reorder``).
    """

    name: str
    flag: str
    default: Any
    help: str
    unit: str = ""
    parse: Parser = str
    text: Callable[[Any], str] = text_of
    show: Callable[[Any], str] | None = None
    metavar: str | None = None
    panel: str | None = None
    aliases: tuple[str, ...] = ()

    @property
    def is_flag(self) -> bool:
        return isinstance(self.default, bool)

    def default_text(self) -> str | None:
        """What the command parses when the flag is absent (None: no value)."""
        if self.default is None or self.is_flag:
            return None
        return (self.show or self.text)(self.default)

    def typer_option(self) -> Any:
        """This row as a ``typer.Option``."""
        import typer

        if self.is_flag:
            return typer.Option(self.default, self.flag, *self.aliases, help=self.help, rich_help_panel=self.panel)
        return typer.Option(
            self.default_text(),
            self.flag,
            *self.aliases,
            parser=self.parse,
            metavar=self.metavar,
            help=self.help,
            rich_help_panel=self.panel,
            show_default=self.default is not None,
        )

    def annotation(self) -> Any:
        if self.is_flag:
            return bool
        return str if self.default is not None else Optional[str]

    def argv(self, value: Any) -> list[str]:
        """The flags that set ``value`` (nothing for None)."""
        if value is None:
            return []
        if self.is_flag:
            on, _, off = self.flag.partition("/")
            if value:
                return [on]
            return [off] if off else []
        return [self.flag, self.text(value)]


class OptionTable:
    """The rows of one set of options, in the order ``--help`` lists them."""

    def __init__(self, rows: Sequence[Option]) -> None:
        self.rows: tuple[Option, ...] = tuple(rows)
        names = [o.name for o in self.rows]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate option names in {names}")
        self._by_name = {o.name: o for o in self.rows}

    def __iter__(self) -> Iterator[Option]:
        return iter(self.rows)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, name: str) -> Option:
        return self._by_name[name]

    def __add__(self, other: "OptionTable") -> "OptionTable":
        return OptionTable(self.rows + other.rows)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.rows)

    def defaults(self) -> dict[str, Any]:
        """Every row's default, by name."""
        return {o.name: o.default for o in self.rows}

    def select(self, *names: str) -> "OptionTable":
        """The rows named, in this order."""
        return OptionTable([self[n] for n in names])

    def replace(self, name: str, **changes: Any) -> "OptionTable":
        """A copy with one row changed (a command whose role differs, e.g. ``snpid run --port 0``)."""
        return OptionTable([replace(o, **changes) if o.name == name else o for o in self.rows])

    def argv(self, values: Mapping[str, Any]) -> list[str]:
        """Flags for ``values`` (rows absent or None are left to their defaults)."""
        out: list[str] = []
        for o in self.rows:
            if o.name in values:
                out += o.argv(values[o.name])
        return out


# ----------------------------------------------------------------------------- commands
def with_options(**tables: OptionTable) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Add tables' rows to a typer command function.

    ``@with_options(plant=PLANT_OPTIONS)`` on ``def run(scenario: str = typer.Argument(...), *,
    plant: dict)`` makes a command with ``scenario`` and one option per row; the function gets
    the parsed values as ``plant={name: value}``. The command's signature is built with
    :mod:`inspect`, which is how typer reads it, so the generated options have typer's help,
    parsing and errors like any other.
    """

    def decorate(func: Callable[..., Any]) -> Callable[..., Any]:
        signature = inspect.signature(func, eval_str=True)
        own = [p for name, p in signature.parameters.items() if name not in tables]
        missing = set(tables) - set(signature.parameters)
        if missing:
            raise TypeError(f"{func.__name__} has no parameter for the tables {sorted(missing)}")
        added = [
            inspect.Parameter(o.name, inspect.Parameter.KEYWORD_ONLY, default=o.typer_option(), annotation=o.annotation())
            for table in tables.values()
            for o in table
        ]
        names = [p.name for p in own + added]
        clash = {n for n in names if names.count(n) > 1}
        if clash:
            raise TypeError(f"{func.__name__}: options declared twice: {sorted(clash)}")

        @functools.wraps(func)
        def command(**kwargs: Any) -> Any:
            grouped = {key: {o.name: kwargs.pop(o.name) for o in table} for key, table in tables.items()}
            return func(**kwargs, **grouped)

        params = own + added
        command.__signature__ = signature.replace(parameters=params)  # type: ignore[attr-defined]
        command.__annotations__ = {p.name: p.annotation for p in params if p.annotation is not inspect.Parameter.empty}
        return command

    return decorate


def one_line(exc: Exception) -> str:
    """A usage error of typer's as one line, naming the command's help."""
    text = " ".join(exc.format_message().split()).replace("Value error, ", "")  # type: ignore[attr-defined]
    ctx = getattr(exc, "ctx", None)
    hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
    return text + hint


def run_cli(app: Any, *, prog: str, args: Sequence[str] | None = None) -> int:
    """Run a typer app; return its exit code. Every usage error, typer's own too, is one line on stderr, code 2."""
    try:
        rv = app(args=None if args is None else list(args), prog_name=prog, standalone_mode=False)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # typer's usage errors (bad value, unknown option): a box of lines otherwise
        if getattr(exc, "exit_code", None) != 2 or not hasattr(exc, "format_message"):
            raise
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare command: the help
            exc.show()  # type: ignore[attr-defined]
            return 2
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    return rv if isinstance(rv, int) else 0
