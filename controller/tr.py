"""Teleo-reactive programs (Nilsson): ordered condition -> action rules.

Every tick the rules are evaluated top to bottom against the current state, and
the first rule whose condition holds runs its *durative* action: the action keeps
running, tick after tick, for exactly as long as its rule stays the first true
one.  Higher rules are the nearer-to-goal or more urgent ones (goal reached,
safety), lower ones make progress (follow the trajectory vector).

Programs load from YAML or JSON:

    program: name
    rules:
      - {name: at-goal, when: at_goal, do: stop}
      - {name: bumped, when: "bumper", do: back_off}
      - {name: follow, when: "true", do: follow_vector}

Conditions are small expressions over the state's named values: numbers, the
names, ``and``/``or``/``not``, comparisons and arithmetic.  They are parsed once
with ``ast`` and only those node kinds are allowed (no calls, attributes or
subscripts), so a rule file cannot run code.
"""
from __future__ import annotations

import ast
import json
import math
import operator
from dataclasses import dataclass, field
from pathlib import Path

from harmonic_mpi.errors import UserError

_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv}
_CMPOPS = {ast.Lt: operator.lt, ast.LtE: operator.le, ast.Gt: operator.gt, ast.GtE: operator.ge,
           ast.Eq: operator.eq, ast.NotEq: operator.ne}


class Condition:
    """A parsed condition; ``names`` are the state values it reads."""

    def __init__(self, text: str):
        self.text = str(text)
        try:
            tree = ast.parse(self.text.strip() or "?", mode="eval")
        except SyntaxError:
            raise ValueError(f"condition {self.text!r} is not an expression") from None
        self.names = set()
        self._check(tree.body)
        self._tree = tree.body

    def _check(self, node):
        if isinstance(node, ast.BoolOp) or isinstance(node, ast.Compare):
            for child in (node.values if isinstance(node, ast.BoolOp) else [node.left, *node.comparators]):
                self._check(child)
            if isinstance(node, ast.Compare) and not all(type(op) in _CMPOPS for op in node.ops):
                raise ValueError(f"condition {self.text!r}: comparison not allowed")
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
            self._check(node.operand)
        elif isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            self._check(node.left)
            self._check(node.right)
        elif isinstance(node, ast.Name):
            if node.id not in ("true", "false"):
                self.names.add(node.id)
        elif isinstance(node, ast.Constant) and isinstance(node.value, (int, float, bool)) \
                and not isinstance(node.value, str):
            pass
        else:
            raise ValueError(f"condition {self.text!r}: {type(node).__name__} is not allowed "
                             f"(only names, numbers, and/or/not, comparisons, + - * /)")

    def __call__(self, state: dict) -> bool:
        return bool(self._eval(self._tree, state))

    def _eval(self, node, s):
        if isinstance(node, ast.BoolOp):
            vals = (self._eval(v, s) for v in node.values)
            return all(vals) if isinstance(node.op, ast.And) else any(vals)
        if isinstance(node, ast.Compare):
            left = self._eval(node.left, s)
            for op, right_node in zip(node.ops, node.comparators):
                right = self._eval(right_node, s)
                if not _CMPOPS[type(op)](left, right):
                    return False
                left = right
            return True
        if isinstance(node, ast.UnaryOp):
            v = self._eval(node.operand, s)
            return (not v) if isinstance(node.op, ast.Not) else -v
        if isinstance(node, ast.BinOp):
            a, b = self._eval(node.left, s), self._eval(node.right, s)
            if isinstance(node.op, ast.Div) and b == 0:
                return math.inf
            return _BINOPS[type(node.op)](a, b)
        if isinstance(node, ast.Name):
            if node.id in ("true", "false"):
                return node.id == "true"
            return s[node.id]
        return node.value


@dataclass
class Rule:
    name: str
    when: Condition
    do: str


@dataclass
class Program:
    name: str
    rules: list
    active: str = None                  # the rule whose action ran last tick
    switches: list = field(default_factory=list)   # (tick, rule name) at each change
    ticks: int = 0

    def select(self, state: dict) -> Rule:
        """The first rule whose condition holds (the last rule should be ``true``)."""
        for rule in self.rules:
            if rule.when(state):
                if rule.name != self.active:
                    self.switches.append((self.ticks, rule.name))
                    self.active = rule.name
                self.ticks += 1
                return rule
        raise RuntimeError(f"program {self.name!r}: no rule holds (the last rule should be 'true')")


def build(spec: dict, actions, names, origin: str = "program") -> Program:
    """A program from its parsed file.  ``actions``: the action names the controller
    can run; ``names``: the state values conditions may read."""
    if not isinstance(spec, dict) or not isinstance(spec.get("rules"), list) or not spec["rules"]:
        raise UserError(f"{origin}: needs a non-empty 'rules' list")
    rules, seen = [], set()
    for i, r in enumerate(spec["rules"]):
        where = f"{origin}: rule {i + 1}"
        if not isinstance(r, dict) or not {"when", "do"} <= set(r):
            raise UserError(f"{where}: needs 'when' and 'do'")
        name = str(r.get("name", f"rule{i + 1}"))
        if name in seen:
            raise UserError(f"{where}: the name {name!r} is used twice")
        seen.add(name)
        try:
            cond = Condition(r["when"] if not isinstance(r["when"], bool) else str(r["when"]).lower())
        except ValueError as e:
            raise UserError(f"{where} ({name}): {e}") from None
        unknown = cond.names - set(names)
        if unknown:
            raise UserError(f"{where} ({name}): unknown state value(s) {', '.join(sorted(unknown))}; "
                            f"known: {', '.join(sorted(names))}")
        if r["do"] not in actions:
            raise UserError(f"{where} ({name}): unknown action {r['do']!r}; "
                            f"known: {', '.join(sorted(actions))}")
        rules.append(Rule(name, cond, r["do"]))
    if rules[-1].when.text.strip() != "true":
        raise UserError(f"{origin}: the last rule must be 'when: true', so that some rule always holds")
    return Program(str(spec.get("program", Path(origin).stem)), rules)


def load(path, actions, names) -> Program:
    """A program from a YAML or JSON file; bad files give one-line UserErrors."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise UserError(f"{path}: cannot read the TR program: {e.strerror or e}") from None
    import yaml
    try:
        spec = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as e:  # json's errors are ValueErrors
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"{path}: not a valid TR program file: {first}") from None
    return build(spec, actions, names, origin=str(path))
