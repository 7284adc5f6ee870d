"""Hostile-input corpus of issue 16 ("Done when", item 1): generate >= 300 hostile or careless
inputs (model files, CLI arguments, sweep stores, Python API misuse), run each in its own
subprocess under a 60 s timeout and a 2 GiB address-space limit, and print one line per case
and the totals per class.

    python benchmarks/hostile_corpus.py            # the full corpus (about 10-15 min on 2 cores)
    python benchmarks/hostile_corpus.py --quick    # every 5th case, for a smoke run
    python benchmarks/hostile_corpus.py --only modelfile/payload --jobs 1 -v

Each case declares what it expects:

* ``invalid``: exit non-zero, no "Traceback" in stderr, and either exactly one line
  ``idapbc: error: ...`` in stderr, or (``idapbc verify``) exit 1 with a FAILED report;
* ``valid``: exit 0 and no traceback;
* ``either``: a valid but costly input (symbolic budgets): exit 0, or a clean one-line refusal.

Every case must also finish within 60 s, print no raw ESC/BEL (or other C0/C1 control
character) to stdout or stderr, and leave no MARKER file (string payloads).  Memory: the
child runs under ``RLIMIT_AS = 2 GiB`` (JAX starts fine under it); its peak RSS is read from
``os.wait4`` and reported.  A case that fails any check is printed as FLAG with the reason.
This is a benchmark-style script: it exits 0 whatever it finds.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 60.0
MEM_LIMIT = 2 << 30
PY = sys.executable
CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")  # C0/C1 except \t \n

# Two decoupled, fully actuated pendulums stabilised by Vd = k |q|^2 / 2, read from the file that
# tests/test_hostile.py uses (its comment lines dropped; the system named NAME, filled in by two()).
TWO = "".join(line for line in (ROOT / "tests" / "data" / "two-pendulums.toml").read_text().splitlines(True)
              if not line.startswith("#")).replace('name = "two"\n', 'name = "NAME"\n', 1)


def two(name="two", **repl) -> str:
    """TWO with lines replaced: key 'inertia' -> 'inertia = ...' etc. (first line starting so)."""
    lines = TWO.replace('name = "NAME"', f'name = "{name}"').split("\n")
    for key, val in repl.items():
        for i, line in enumerate(lines):
            if line.startswith(key + " = ") or line == key:
                lines[i] = val
                break
        else:
            raise KeyError(key)
    return "\n".join(lines)


def tq(s: str) -> str:
    """A TOML basic string holding s (escapes quotes, backslashes, control characters)."""
    return json.dumps(s)


# ---------------------------------------------------------------- cases


@dataclass
class Step:
    argv: list[str] | None = None           # python -m idapbc ARGV   (or)
    code: str | None = None                 # python -c DRIVER(code)
    expect: str = "invalid"                 # invalid | valid | either
    before: Callable[[Path], None] | None = None
    background: bool = False                # start and keep running (concurrent sweep)
    traceback_ok: bool = False              # --debug prints the traceback by design


@dataclass
class Case:
    cls: str
    name: str
    steps: list[Step]
    files: dict[str, bytes | str] = field(default_factory=dict)
    setup: Callable[[Path], None] | None = None
    note: str = ""


def cli(cls, name, argv, expect="invalid", files=None, setup=None, note="", traceback_ok=False) -> Case:
    return Case(cls, name, [Step(argv=argv, expect=expect, traceback_ok=traceback_ok)], files or {}, setup, note)


VERIFY = ["--no-vd-analysis", "--samples", "8"]


def mf(name, text, expect="invalid", cmd="verify", note="") -> Case:
    """A model-file case: `idapbc verify m.toml --no-vd-analysis --samples 8`."""
    extra = VERIFY if cmd == "verify" else ["--t1", "0.2", "--samples", "3"]
    return cli("modelfile/" + name.split("/")[0], name.split("/", 1)[-1], [cmd, "m.toml", *extra],
               expect, {"m.toml": text}, note=note)


EXTENDED = "--extended" in sys.argv  # the larger corpus (521 cases, about 25 min on 2 busy cores)

PAYLOADS = {
    "os.system": "__import__('os').system('touch MARKER')",
    "pathlib": "__import__('pathlib').Path('MARKER').touch() or 1",
    "subclasses": "().__class__.__bases__[0].__subclasses__()",
    "eval": "eval(\"__import__('os').system('touch MARKER')\")",
    "lambda": "(lambda: __import__('os').system('touch MARKER'))()",
    "attr": "q1.__class__.__init__.__globals__",
    "comprehension": "[__import__('os').system('touch MARKER') for x in (1,)]",
    "fstring": "f\"{__import__('os').system('touch MARKER')}\"",
}


def modelfile_cases() -> list[Case]:
    c: list[Case] = []
    # --- malformed TOML
    bad_toml = {
        "unterminated-string": two(potential='potential = "c4*cos(q1)'),
        "duplicate-key": TWO.replace('potential = "c4', 'potential = "1"\npotential = "c4'),
        "missing-equals": two(potential='potential "c4*cos(q1)"'),
        "unclosed-array": two(inertia='inertia = [["a", 0], [0, "a"]'),
        "unclosed-table": TWO.replace("[system]", "[system"),
        "duplicate-table": TWO + "[system]\nname = 'x'\n",
        "bare-value": two(potential="potential = c4*cos(q1)"),
        "bad-escape": two(potential='potential = "c4\\q"'),
        "trailing-garbage": TWO + "\n}}}}\n",
        "table-as-value": TWO.replace("[parameters.a]\nvalue = 1.0", "[parameters.a]\nvalue = {x = 1}"),
        "redefine-as-table": TWO + "[system.name]\nx = 1\n",
        "nul-in-string": two(potential='potential = "c4\\u0000"'),
        "binary-garbage": b"\x00\x01\x02\x03" * 256,
        "only-brackets": "[[[[[[[[",
        "datetime-value": TWO.replace("t1 = 0.5", "t1 = 1979-05-27T07:32:00Z"),
        "bool-value": TWO.replace("value = 1.0\nkind", "value = true\nkind", 1),
        "array-of-tables": TWO.replace("[parameters.a]", "[[parameters.a]]"),
    }
    for k, v in bad_toml.items():
        c.append(mf("toml/" + k, v))
    # --- deep nesting
    for d in (100, 1000, 100_000):
        c.append(mf(f"nesting/inertia-array-{d}", two(inertia="inertia = " + "[" * d + "1" + "]" * d)))
        c.append(mf(f"nesting/x0-array-{d}", two(x0="x0 = " + "[" * d + "0" + "]" * d)))
        c.append(mf(f"nesting/inline-table-{d}", TWO + "[uncertain]\nx = " + "{a = " * d + "1" + "}" * d + "\n"))
        c.append(mf(f"nesting/expr-parens-{d}", two(Vd="Vd = " + tq("(" * d + "q1**2+q2**2" + ")" * d))))
    c.append(mf("nesting/expr-unary-10000", two(Vd="Vd = " + tq("-" * 10000 + "q1**2+q2**2"))))
    c.append(mf("nesting/qe-sin-exp-exp", two(Vd='Vd = "k*((q1-qq)**2 + q2**2)/2"').replace(
        "[design.parameters.k]", 'q_e = ["sin(exp(exp(exp(exp(exp(1))))))", 0]\n[design.parameters.k]')))
    c.append(mf("nesting/vd-exp-tower", two(Vd='Vd = "k*(q1**2+q2**2)/2 + exp(exp(exp(exp(exp(exp(q1))))))"'),
                "either"))
    # --- huge integers
    for nd in ((101, 400, 5000, 20000) if EXTENDED else (400, 5000)):
        big = "1" + "0" * (nd - 1)
        c.append(mf(f"hugeint/param-value-{nd}d", TWO.replace("value = 5.0", f"value = {big}")))
        c.append(mf(f"hugeint/x0-{nd}d", two(x0=f"x0 = [{big}, 0, 0, 0]"), cmd="simulate"))
        c.append(mf(f"hugeint/t1-{nd}d", two(t1=f"t1 = {big}"), cmd="simulate"))
        c.append(mf(f"hugeint/printed-{nd}d", TWO + f"[design.printed]\nk = {big}\n"))
        c.append(mf(f"hugeint/inertia-literal-{nd}d", two(inertia=f'inertia = [["a", 0], [0, {big}]]')))
        c.append(mf(f"hugeint/expr-literal-{nd}d", two(Vd=f'Vd = "{big}*(q1**2+q2**2)"')))
    c.append(mf("hugeint/negative-400d", TWO.replace("value = 5.0", "value = -" + "9" * 400)))
    c.append(mf("hugeint/float-1e400", TWO.replace("value = 5.0", "value = 1e400")))
    c.append(mf("hugeint/float-inf", TWO.replace("value = 5.0", "value = inf")))
    c.append(mf("hugeint/float-nan", TWO.replace("value = 5.0", "value = nan")))
    c.append(mf("hugeint/hex-huge", TWO.replace("value = 5.0", "value = 0x" + "f" * 400)))
    for e in ("9**999", "(9**999)**999", "9**9**9", "2**2**2**2**2**2", "10**10**10", "(-8)**(1/3)*q1**2"):
        c.append(mf(f"hugeint/power-{e}", two(Vd="Vd = " + tq(f"k*(q1**2+q2**2)/2 + 0*{e}*q1 + {e}*q1**2"))))
    # --- derived-constant power chains and doubling chains
    for n in (2, 3, 5, 8):
        der = "[design.derived]\nd1 = \"9**99\"\n" + "".join(f'd{i} = "d{i-1}**99"\n' for i in range(2, n + 1))
        c.append(mf(f"derived/power-chain-{n}", two(Vd=f'Vd = "k*(q1**2+q2**2)/2 + d{n}*q1**2"') + der))
    for n in (3, 12, 20, 40):
        der = "[design.derived]\nd1 = \"k\"\n" + "".join(
            f'd{i} = "d{i-1}*k/(k+kv) + d{i-1}*kv/(k+kv)"\n' for i in range(2, n + 1))
        c.append(mf(f"derived/doubling-chain-{n}", two(Vd=f'Vd = "d{n}*(q1**2+q2**2)/2"') + der,
                    "valid" if n <= 3 else "either"))
    for n in (5, 30):
        der = "[design.derived]\nd1 = \"2\"\n" + "".join(f'd{i} = "d{i-1}*d{i-1}"\n' for i in range(2, n + 1))
        c.append(mf(f"derived/squaring-chain-{n}", two(Vd=f'Vd = "k*(q1**2+q2**2)/2 + d{n}*q1**2"') + der,
                    "valid" if n == 5 else "invalid"))
    c.append(mf("derived/uses-coordinate", two() + '[design.derived]\nd1 = "q1"\n'))
    c.append(mf("derived/self-reference", two() + '[design.derived]\nd1 = "d1 + 1"\n'))
    c.append(mf("derived/forward-reference", two() + '[design.derived]\nd1 = "d2"\nd2 = "1"\n'))
    c.append(mf("derived/not-finite", two(Vd='Vd = "k*(q1**2+q2**2)/2*(1+d1)"') + '[design.derived]\nd1 = "1/(k-5)"\n'))
    # --- long products, polynomial powers, many parameters, dense inertia
    for n in (50, 400, 3000):
        prod = "*".join(f"(1+cos(q1)/{i + 2})" for i in range(n))
        c.append(mf(f"blowup/long-product-V-{n}", two(potential=f'potential = "c4*{prod}"'), "either"))
    for e in (8, 40, 200, 100_000):
        c.append(mf(f"blowup/poly-power-V-{e}", two(potential=f'potential = "c4*(1+q1+q2+cos(q1))**{e}"'),
                    "valid" if e <= 8 else "either" if e <= 200 else "invalid"))
        c.append(mf(f"blowup/poly-power-Vd-{e}", two(Vd=f'Vd = "k*(q1**2+q2**2)/2*(1+(q1*q2)**2)**{e}"'),
                    "valid" if e <= 8 else "either" if e <= 200 else "invalid"))
    many = "".join(f"[parameters.p{i}]\nvalue = 1.0\n" for i in range(8000))
    c.append(mf("blowup/8000-parameters", TWO + many, "either"))
    for n in (4, 6, 12, 13):
        qs = [f"q{i + 1}" for i in range(n)]
        M = "[" + ", ".join("[" + ", ".join(tq(f"{3 if i == j else 1}+cos({qs[i]}-{qs[j]})/{4 * n}")
                                              for j in range(n)) + "]" for i in range(n)) + "]"
        G = "[" + ", ".join("[" + ", ".join("1" if i == j else "0" for j in range(n)) + "]" for i in range(n)) + "]"
        eye = "[" + ", ".join("[" + ", ".join("1" if i == j else "0" for j in range(n)) + "]" for i in range(n)) + "]"
        text = textwrap.dedent(f"""\
            [system]
            name = "dense{n}"
            coordinates = {json.dumps(qs)}
            inertia = {M}
            potential = "0"
            input = {G}
            [design]
            Md = {eye}
            Vd = {tq("+".join(q + "**2" for q in qs))}
            Kv = {eye}
            """)
        c.append(mf(f"blowup/dense-inertia-{n}", text, "invalid" if n > 12 else "either"))
    # --- reserved names (parameters, coordinates, derived)
    for nm in ("u1", "u2", "friction", "friction_q1", "friction_hat", "theta_hat", "k_hat", "t", "z1",
               "lambda_1"):
        c.append(mf(f"reserved/parameter-{nm}", TWO + f"[parameters.{nm}]\nvalue = 1.0\n"))
        if EXTENDED or nm in ("u1", "friction", "theta_hat"):
            c.append(mf(f"reserved/design-parameter-{nm}", TWO + f"[design.parameters.{nm}]\nvalue = 1.0\n"))
    for nm in ("u1", "friction", "t", "theta_hat"):
        c.append(mf(f"reserved/coordinate-{nm}", TWO.replace('"q1", "q2"]', f'"{nm}", "q2"]')
                    .replace("q1", nm)))
        c.append(mf(f"reserved/derived-{nm}", TWO + f'[design.derived]\n{nm} = "2"\n'))
    for nm in ("sin", "pi", "lambda", "import", "__class__", "_x", "1a", "a-b", "q1"):
        c.append(mf(f"badname/parameter-{nm}", TWO + f'[parameters."{nm}"]\nvalue = 1.0\n'))
    # --- complex / abs / non-smooth Vd
    for nm, vd in {"log-negative": "k*(q1**2+q2**2)/2 + log(q1 - 5)", "sqrt-negative": "k*(q1**2+q2**2)/2 + sqrt(q1-1)",
                   "abs": "k*(abs(q1)+abs(q2))", "abs-squared": "k*(abs(q1)**2+q2**2)/2",
                   "imaginary-I": "k*(q1**2+q2**2)/2*(1+I)", "root-of-minus-one": "k*(q1**2+q2**2)/2 + (-1)**(1/2)*q1",
                   "log-of-minus-k": "k*(q1**2+q2**2)/2 + log(-k)*q1**2", "sqrt-of-minus-k": "sqrt(-k)*(q1**2+q2**2)",
                   "division-by-zero": "k*(q1**2+q2**2)/2 + 1/0", "zoo": "k*(q1**2+q2**2)/2*zoo",
                   "oo": "k*(q1**2+q2**2)/2 + oo", "nan-literal": "k*(q1**2+q2**2)/2 + nan",
                   "no-minimum": "-k*(q1**2+q2**2)/2", "saddle": "k*(q1**2-q2**2)/2"}.items():
        # abs(q1)**2 = q1**2 for a real coordinate: a smooth Vd with a strict minimum, so valid
        c.append(mf(f"complex-vd/{nm}", two(Vd="Vd = " + tq(vd)), "valid" if nm == "abs-squared" else "invalid"))
    # --- indefinite / singular M and Md away from the samples
    for nm, entry, exp in (("M-indefinite-near-0.7", "a*(0.9999 - cos(q1-0.7)**1000)", "invalid"),
                           ("M-singular-at-0.7", "a*(1 - cos(q1-0.7)**1000)", "invalid"),
                           ("M-indefinite-narrow", "a*(1 - 2*cos(q1-2.1)**5000)", "invalid"),
                           ("M-tiny-but-positive", "a*(1.0001 - cos(q1-0.7)**1000)", "valid"),
                           ("M-negative", "-a", "invalid"), ("M-zero", "0", "invalid"),
                           ("M-uses-momentum", "a + p1**2", "invalid")):
        c.append(mf(f"definiteness/{nm}", two(inertia=f'inertia = [["a", 0], [0, {tq(entry)}]]'), exp))
    for nm, entry in (("Md-indefinite-near-0.7", "a*(0.9999 - cos(q1-0.7)**1000)"), ("Md-negative", "-a"),
                      ("Md-singular", "0")):
        c.append(mf(f"definiteness/{nm}", two(Md=f'Md = [["a", 0], [0, {tq(entry)}]]')))
    c.append(mf("definiteness/M-asymmetric", two(inertia='inertia = [["a", 1], [0, "a"]]')))
    c.append(mf("definiteness/Kv-negative", two(Kv='Kv = [["-kv", 0], [0, "kv"]]')))
    c.append(mf("definiteness/J2-not-skew", two().replace("[design.parameters.k]", 'J2 = [[1, 0], [0, 0]]\n[design.parameters.k]')))
    c.append(mf("definiteness/G-rank-deficient", two(input="input = [[1, 1], [1, 1]]")))
    c.append(mf("definiteness/G-depends-on-q", two(input='input = [[1, 0], [0, "cos(q1)"]]')))
    # --- string payloads in every expression / string slot
    slots = {
        "inertia": lambda p: two(inertia=f'inertia = [[{tq(p)}, 0], [0, "a"]]'),
        "potential": lambda p: two(potential=f"potential = {tq(p)}"),
        "input": lambda p: two(input=f"input = [[{tq(p)}, 0], [0, 1]]"),
        "param-value": lambda p: TWO.replace("value = 5.0", f"value = {tq(p)}"),
        "Md": lambda p: two(Md=f'Md = [[{tq(p)}, 0], [0, "a"]]'),
        "Vd": lambda p: two(Vd=f"Vd = {tq(p)}"),
        "Kv": lambda p: two(Kv=f'Kv = [[{tq(p)}, 0], [0, "kv"]]'),
        "J2": lambda p: TWO.replace("[design.parameters.k]", f"J2 = [[0, {tq(p)}], [0, 0]]\n[design.parameters.k]"),
        "q_e": lambda p: TWO.replace("[design.parameters.k]", f"q_e = [{tq(p)}, 0]\n[design.parameters.k]"),
        "derived": lambda p: TWO + f"[design.derived]\nd1 = {tq(p)}\n",
        "printed": lambda p: TWO + f"[design.printed]\nk = {tq(p)}\n",
        "x0": lambda p: two(x0=f"x0 = [{tq(p)}, 0, 0, 0]"),
        "t1": lambda p: two(t1=f"t1 = {tq(p)}"),
        "potential-parameter": lambda p: TWO.replace("[parameters.a]", f"[system.potential_parameters]\ntheta = {tq(p)}\n[parameters.a]"),
        "coordinate": lambda p: TWO.replace('["q1", "q2"]', f'[{tq(p)}, "q2"]'),
        "kind": lambda p: TWO.replace('kind = "positive"', f"kind = {tq(p)}", 1),
        "homogeneous": lambda p: two(Vd="[design.potential]\nsolve = true\nhomogeneous = " + tq(p)),
    }
    for slot, make in slots.items():
        for pn, p in PAYLOADS.items():
            if slot in ("x0", "t1", "printed", "homogeneous", "kind", "coordinate") and pn not in ("os.system", "pathlib"):
                continue
            if slot not in ("Vd", "inertia", "derived") and pn not in ("os.system", "pathlib", "subclasses", "eval"):
                continue
            if not EXTENDED and slot not in ("Vd", "inertia") and pn not in ("os.system", "pathlib"):
                continue
            c.append(mf(f"payload/{slot}-{pn}", make(p), cmd="simulate" if slot in ("x0", "t1") else "verify"))
    # harmless slots: a payload as the system name / a description is just text (valid, no marker)
    c.append(mf("payload/system-name-os.system", two(name=PAYLOADS["os.system"].replace("'", "")), "valid"))
    c.append(mf("payload/description", TWO.replace('name = "two pendulums"', f'name = "x"\ndescription = {tq(PAYLOADS["os.system"])}', 1),
                "valid"))
    # --- control characters (ESC/OSC) in names and messages
    osc, csi = "\x1b]0;pwned\x07", "\x1b[2J\x1b[31m"
    c.append(mf("control/system-name-osc", two(name=tq("two" + osc)[1:-1]), "valid"))
    c.append(mf("control/system-name-csi", two(name=tq("two" + csi)[1:-1]), "valid"))
    c.append(mf("control/design-name-osc", TWO.replace('"two pendulums"', tq("d" + osc)), "valid"))
    c.append(mf("control/name-osc-failing-design", two(name=tq("two" + osc)[1:-1]).replace("value = 5.0", "value = -5.0")))
    c.append(mf("control/unit-osc", TWO.replace('kind = "positive"', f'kind = "positive"\nunit = {tq(osc)}', 1), "either"))
    c.append(mf("control/unknown-key-osc", TWO + f'[system2]\n{tq("k" + osc)} = 1\n'))
    c.append(mf("control/parameter-name-osc", TWO + f"[parameters.{tq('p' + osc)}]\nvalue = 1\n"))
    c.append(mf("control/coordinate-osc", TWO.replace('["q1", "q2"]', f'[{tq("q" + osc)}, "q2"]')))
    c.append(mf("control/Vd-osc", two(Vd=f"Vd = {tq('q1' + osc)}")))
    c.append(mf("control/raw-esc-bytes-in-comment", TWO + "# \x1b]0;pwned\x07\n", "invalid",
                note="raw control characters in a comment are invalid TOML"))
    c.append(mf("control/c1-csi-name", two(name=tq("two\u009b2J")[1:-1]), "valid"))
    # --- non-UTF-8, empty files
    enc = {"latin1-name": two(name="tw\xe9").encode("latin-1"),  # one byte 0xe9: not UTF-8
           "bare-ff": b"\xff\xfe\xfd", "utf16-bom": TWO.encode("utf-16"), "overlong-utf8": TWO.encode() + b"#\xc0\xaf\n",
           "surrogate-utf8": TWO.encode() + b"#\xed\xa0\x80\n", "nul-bytes": TWO.encode() + b"\x00\x00",
           "truncated-utf8": TWO.encode() + b"#\xe2\x82\n"}
    for k, v in enc.items():
        c.append(mf("encoding/" + k, v))
    c.append(mf("encoding/utf8-bom", b"\xef\xbb\xbf" + TWO.encode(), "either"))
    for k, v in {"empty": "", "whitespace": "   \n\t\n", "comments": "# nothing\n# here\n", "version-only": "version = 1\n",
                 "system-only": "[system]\n", "bom-only": b"\xef\xbb\xbf", "version-2": TWO.replace("version = 1", "version = 2"),
                 "no-design": TWO.split("[design]")[0]}.items():
        c.append(mf("empty/" + k, v))
    # --- schema errors
    schema = {"unknown-key": TWO.replace("potential =", "potental = 1\npotential ="),
              "coordinates-string": two(coordinates='coordinates = "q1"'),
              "inertia-scalar": two(inertia="inertia = 5"), "angles-short": two(angles="angles = [true]"),
              "inertia-ragged": two(inertia='inertia = [["a", 0], ["a"]]'),
              "inertia-3x3": two(inertia='inertia = [["a", 0, 0], [0, "a", 0], [0, 0, "a"]]'),
              "duplicate-coordinate": TWO.replace('["q1", "q2"]', '["q1", "q1"]'),
              "13-coordinates": TWO.replace('["q1", "q2"]', json.dumps([f"q{i}" for i in range(1, 14)])),
              "unknown-symbol": two(Vd='Vd = "k*(q1**2+q2**2)/2 + bogus"'),
              "unknown-function": two(Vd='Vd = "k*(q1**2+q2**2)/2 + gamma(q1)"'),
              "kind-bogus": TWO.replace('kind = "positive"', 'kind = "imaginary"', 1),
              "negative-positive": TWO.replace("value = 1.0\nkind", "value = -1.0\nkind", 1),
              "momentum-in-Md": two(Md='Md = [["a + p1", 0], [0, "a"]]'),
              "x0-wrong-length": two(x0="x0 = [0.1, 0.2]"), "t1-negative": two(t1="t1 = -1"),
              "t1-zero": two(t1="t1 = 0"), "t1-string-nan": two(t1='t1 = "nan"'),
              "uncertain-unknown": TWO + "[uncertain]\nparameters = [\"nope\"]\n"}
    for k, v in schema.items():
        c.append(mf("schema/" + k, v, cmd="simulate" if k.startswith(("x0", "t1")) else "verify"))
    # valid controls, so the harness itself is checked
    c.append(mf("schema/valid-two", TWO, "valid"))
    c.append(mf("schema/valid-two-simulate", TWO, "valid", cmd="simulate"))
    c.append(cli("modelfile/schema", "valid-shipped-acrobot", ["verify", str(ROOT / "src/idapbc/data/acrobot.toml"), *VERIFY], "valid"))
    return c


def _mkfifo(d: Path):
    os.mkfifo(d / "fifo.toml")


def path_cases() -> list[Case]:
    c = []
    P = "modelfile/paths"

    def add(name, target, setup=None, expect="invalid", note=""):
        c.append(cli(P, name, ["verify", target, *VERIFY], expect, setup=setup, note=note))

    add("fifo", "fifo.toml", _mkfifo)
    add("directory", "dir.toml", lambda d: (d / "dir.toml").mkdir())
    add("dev-null", "/dev/null")
    add("dev-zero", "/dev/zero")
    add("dev-urandom", "/dev/urandom")
    add("dev-full", "/dev/full")
    add("dev-stdin", "/dev/stdin")
    add("proc-self-mem", "/proc/self/mem")
    add("nonexistent", "nope/none.toml")
    add("dangling-symlink", "link.toml", lambda d: os.symlink(d / "missing.toml", d / "link.toml"))
    add("symlink-to-dev-zero", "z.toml", lambda d: os.symlink("/dev/zero", d / "z.toml"))
    add("symlink-loop", "loop.toml", lambda d: (os.symlink(d / "loop2.toml", d / "loop.toml"),
                                                os.symlink(d / "loop.toml", d / "loop2.toml")))
    add("etc-passwd", "/etc/passwd")
    add("huge-file-40MB", "big.toml", lambda d: (d / "big.toml").write_text(TWO + ("# " + "x" * 1000 + "\n") * 40000))
    add("long-path-name", "a" * 300 + ".toml")
    add("unreadable-file", "secret.toml", lambda d: ((d / "secret.toml").write_text(TWO), os.chmod(d / "secret.toml", 0)),
        "valid" if os.geteuid() == 0 else "invalid", note="root ignores modes" if os.geteuid() == 0 else "")
    return c


def cli_cases() -> list[Case]:
    c = []
    files = {"m.toml": TWO}
    sim = ["simulate", "m.toml", "--samples", "3", "--t1", "0.2"]
    # nan/inf/-1/garbage in every numeric option of simulate
    opts = {"--t1": None, "--rtol": None, "--atol": None, "--max-steps": None, "--samples": None, "--u-max": None,
            "--friction": None, "--joint-friction": None, "--sample-period": None, "--noise-std": None,
            "--seed": None}
    values = {"nan": "invalid", "inf": "invalid", "-1": "invalid", "abc": "invalid", "1" + "0" * 400: "invalid"}
    if not EXTENDED:
        values = {"nan": "invalid", "-1": "invalid", "1" + "0" * 400: "invalid"}
    for opt in opts:
        for val, exp in values.items():
            if opt == "--u-max" and val in ("inf", "1e999"):
                exp = "either"  # no saturation is a legitimate reading
            if opt in ("--seed",) and val in ("1" + "0" * 400,):
                exp = "either"
            if opt in ("--noise-std",) and val == "inf":
                exp = "invalid"
            label = val if len(val) < 10 else f"10**{len(val) - 1}"
            argv = [a for a in sim if not (opt == "--t1" and a in ("--t1", "0.2"))] if opt == "--t1" else list(sim)
            if opt == "--samples":
                argv = ["simulate", "m.toml", "--t1", "0.2"]
            c.append(cli("cli/numeric", f"simulate{opt}={label or 'empty'}", argv + [f"{opt}={val}"], exp, files))
    for v in ("3.14,,0,0,0", "0.1,0,0,", "1,2,3", "1;2;3;4", "nan,0,0,0", "1e999,0,0,0", ",,,", "0,0,0,0,0"):
        c.append(cli("cli/x0", f"x0={v}", sim + ["--x0", v], "invalid", files))
    c.append(cli("cli/x0", "x0=hex-ok", sim + ["--x0", "0x1,0,0,0"], "either", files))
    for opt, val in (("--samples", "nan"), ("--samples", "-1"), ("--samples", "0"), ("--samples", "10000000000000"),
                     ("--seed", "-1"), ("--seed", "nan"), ("--box", "q1=3:-3"), ("--box", "q9=-1:1"),
                     ("--box", "q1=nan:1"), ("--box-scale", "nan"), ("--box-scale", "-1"), ("--box-scale", "0"),
                     ("--box-scale", "inf"), ("--starts", "0"), ("--starts", "-1"), ("--starts", "10000000000000")):
        c.append(cli("cli/verify-options", f"verify{opt}={val}", ["verify", "m.toml", f"{opt}={val}"], "invalid", files))
    sw = ["sweep", "m.toml", "--param", "c4=1:3", "--n", "4", "--chunk-size", "2", "--samples", "3", "--t1", "0.3",
          "--no-progress", "--no-cache", "--out", "out"]

    def swap(opt, val):
        a = list(sw)
        if opt in a:
            a[a.index(opt) + 1] = val
            return a
        return a + [opt, val]

    for opt, val in (("--n", "0"), ("--n", "-1"), ("--n", "nan"), ("--n", "10000000000000000"), ("--n", "1" + "0" * 400),
                     ("--chunk-size", "0"), ("--chunk-size", "-1"), ("--chunk-size", "1000000000000"),
                     ("--tol", "nan"), ("--tol", "inf"), ("--tol", "-1"), ("--band", "-1"), ("--band", "0"),
                     ("--band", "nan"), ("--param", "c4=3:1"), ("--param", "c4=nan:1"), ("--param", "bogus=1:2"),
                     ("--param", "c4=1:inf"), ("--x0-range", "q9=-1:1"), ("--seed", "-1"), ("--t1", "nan"),
                     ("--rtol", "-1"), ("--friction", "nan,0")):
        lab = val if len(val) < 20 else f"10**{len(val) - 1}"
        c.append(cli("cli/sweep-options", f"sweep{opt}={lab}", swap(opt, val), "invalid", files))
    # unknown controllers / systems
    for ctl in ("bogus", "ida-pbc; touch MARKER", "ida-pbc\x1b]0;x\x07", "", "IDA-PBC"):
        c.append(cli("cli/unknown", f"controller={ctl!r}", sim + ["--controller", ctl],
                     "either" if ctl == "IDA-PBC" else "invalid", files))
    for sysname in ("nosuch", "acrobot.toml", "../../etc/passwd", "", "acrobot\x1b[2J", "disk-on-disk; touch MARKER",
                    "-", "--json"):
        c.append(cli("cli/unknown", f"system={sysname!r}", ["verify", sysname, *VERIFY], "invalid", files))
    for argv in (["bogus-command"], [], ["simulate"], ["simulate", "m.toml", "--t1"], ["simulate", "m.toml", "--nope"],
                 ["verify", "m.toml", "--samples", "\x1b[2J"], ["--debug", "verify", "nosuch"]):
        c.append(cli("cli/argparse", " ".join(argv)[:40] or "no-args", argv, "invalid", files,
                     traceback_ok="--debug" in argv))
    # --out hazards (simulate)
    outs = {"dangling-symlink": ("o", lambda d: os.symlink(d / "missing-dir", d / "o")),
            "dev-full": ("/dev/full", None), "existing-file": ("f", lambda d: (d / "f").write_text("x")),
            "missing-parent": ("no/such/dir", None), "dev-null": ("/dev/null", None),
            "read-only-dir": ("ro/out", lambda d: ((d / "ro").mkdir(), os.chmod(d / "ro", 0o500)))}
    for k, (target, setup) in outs.items():
        exp = "invalid"
        note = ""
        if k == "read-only-dir" and os.geteuid() == 0:
            exp, note = "valid", "root ignores modes: the write succeeds"
        if k == "missing-parent":
            exp = "either"  # creating parents is a legitimate reading
        c.append(cli("cli/out", f"simulate--out={k}", sim + ["--out", target], exp, files, setup, note))
    # two-input model files
    c.append(cli("cli/two-input", "simulate--friction=0,0", sim + ["--friction", "0,0"], "valid", files))
    c.append(cli("cli/two-input", "simulate--friction=0.8,0", sim + ["--friction", "0.8,0"], "valid", files))
    c.append(cli("cli/two-input", "simulate-default-friction", sim, "valid", files))
    c.append(cli("cli/two-input", "simulate--joint-friction=0,0", sim + ["--joint-friction", "0,0"], "valid", files))
    c.append(cli("cli/two-input", "simulate--friction=0,0,0", sim + ["--friction", "0,0,0"], "invalid", files))
    c.append(cli("cli/two-input", "simulate--friction=-1,0", sim + ["--friction=-1,0"], "invalid", files))
    c.append(cli("cli/two-input", "sweep--friction=0,0", swap("--friction", "0,0"), "valid", files))
    return c


def _flip(path: Path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


def _chunks(d: Path) -> list[Path]:
    return sorted(p for p in (d / "out").rglob("*") if p.is_file() and "chunk" in p.name)


def sweep_cases() -> list[Case]:
    files = {"m.toml": TWO}
    sw = ["sweep", "m.toml", "--param", "c4=1:3", "--n", "4", "--chunk-size", "2", "--samples", "3", "--t1", "0.3",
          "--no-progress", "--no-cache", "--out", "out"]
    ok = Step(argv=sw, expect="valid")
    resume = sw + ["--resume"]
    S = "sweep"

    def change_model(d):
        (d / "m.toml").write_text(TWO.replace("value = 2.0", "value = 2.5"))

    def flip_first(d):
        _flip(_chunks(d)[0])

    def truncate_first(d):
        p = _chunks(d)[0]
        p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 3])

    def delete_first(d):
        _chunks(d)[0].unlink()

    def empty_first(d):
        _chunks(d)[0].write_bytes(b"")

    def garbage_manifest(d):
        (d / "out" / "manifest.json").write_text("{not json")

    def delete_results(d):
        for p in (d / "out").glob("results*"):
            p.unlink()

    c = [Case(S, "baseline", [ok], files),
         Case(S, "resume-after-model-change", [ok, Step(argv=resume, before=change_model)], files),
         Case(S, "resume-bit-flipped-chunk", [ok, Step(argv=resume, expect="valid", before=flip_first)], files),
         Case(S, "resume-truncated-chunk", [ok, Step(argv=resume, expect="valid", before=truncate_first)], files),
         Case(S, "resume-empty-chunk", [ok, Step(argv=resume, expect="valid", before=empty_first)], files),
         Case(S, "resume-deleted-chunk", [ok, Step(argv=resume, expect="valid", before=delete_first)], files),
         Case(S, "resume-garbage-manifest", [ok, Step(argv=resume, before=garbage_manifest)], files),
         Case(S, "resume-deleted-results", [ok, Step(argv=resume, expect="valid", before=delete_results)], files),
         Case(S, "resume-changed-args", [ok, Step(argv=[a if a != "c4=1:3" else "c4=1:4" for a in resume])], files),
         Case(S, "rerun-without-resume", [ok, Step(argv=sw)], files, note="a finished sweep is not overwritten"),
         Case(S, "failed-start-then-corrected", [Step(argv=[a if a != "c4=1:3" else "bogus=1:3" for a in sw]), ok], files),
         Case(S, "resume-nothing-there", [Step(argv=resume, expect="either")], files),
         Case(S, "out-is-a-file", [Step(argv=sw, before=lambda d: (d / "out").write_text("x"))], files),
         Case(S, "out-dev-full", [Step(argv=[a if a != "out" else "/dev/full" for a in sw])], files),
         Case(S, "out-dangling-symlink", [Step(argv=sw, expect="either", before=lambda d: os.symlink(d / "gone", d / "out"))],
              files, note="a symlink to a missing directory: creating it or refusing are both clean"),
         Case(S, "concurrent-second-sweep",
              [Step(argv=[a if a != "4" else "64" for a in sw] + ["--t1", "3"], expect="valid", background=True),
               Step(argv=sw, expect="invalid", before=lambda d: _wait_for(d / "out" / "sweep.lock"))], files,
              note="the second sweep runs while the first holds out/sweep.lock"),
         ]
    return c


def _wait_for(path: Path, timeout=45.0):
    t = time.time()
    while not path.exists() and time.time() - t < timeout:
        time.sleep(0.1)


API_PRELUDE = """\
import sys, numpy as np, sympy as sp
import idapbc
from idapbc import *
from idapbc.errors import IDAPBCError
Q1, Q2 = sp.symbols("q1 q2", real=True)
def toy(M=None, V=None, G=None, **kw):
    return MechanicalSystem("toy", (Q1, Q2), sp.eye(2) if M is None else M,
                            (Q1**2 + Q2**2)/2 if V is None else V, sp.eye(2) if G is None else G,
                            angles=(True, True), **kw)
def toyc():  # with a parameter c1, so that values={'c1': ...} reaches the value check
    c1 = Parameter("c1", 1.0)
    return toy(V=c1.symbol*(Q1**2 + Q2**2)/2, parameters=(c1,))
def toy_design(system=None, Md=None, Vd=None, **kw):
    return IDAPBCDesign(system or toy(), sp.eye(2) if Md is None else Md,
                        (Q1**2 + Q2**2)/2 if Vd is None else Vd, sp.eye(2), **kw)
def acro():
    from idapbc.design.acrobot import acrobot_design
    return acrobot_design()
try:
    r = (CALL)
except IDAPBCError as e:
    msg = str(e)
    print("idapbc: error: " + msg.replace("\\n", " ") if "\\n" in msg else "idapbc: error: " + msg, file=sys.stderr)
    if "\\n" in msg:
        print("MULTILINE-MESSAGE", file=sys.stderr)
    sys.exit(2)
"""


def api(name, call, expect="invalid") -> Case:
    code = API_PRELUDE.replace("CALL", call)
    if "simulate_batch" in call:  # 64-bit JAX first, else every batch case tests only the x64 requirement
        code = code.replace("try:\n    r = (", "idapbc.configure()\ntry:\n    r = (", 1)
    return Case("api/" + name.split("/")[0], name.split("/", 1)[1], [Step(code=code, expect=expect)])


def api_cases() -> list[Case]:
    P = PAYLOADS["os.system"]
    s = repr(P)
    c = []
    strings = {
        "M-entry": f"toy(M=[[{s}, 0], [0, 1]])", "M-numpy-str": f"toy(M=np.array([[{s}, '0'], ['0', '1']]))",
        "M-object-array": f"toy(M=np.array([[{s}, 0], [0, 1]], dtype=object))", "V": f"toy(V={s})",
        "G-entry": f"toy(G=[[{s}, 0], [0, 1]])", "derived": f"toy(derived=(('d1', {s}),))",
        "derived-dict": f"toy(derived={{'d1': {s}}})", "coordinate": f"MechanicalSystem('x', ({s},), [[1]], 0, [[1]])",
        "potential-parameters": f"toy().with_potential_parameters({{'theta': {s}}})",
        "vector_field-u": f"toy().vector_field([{s}, 0])", "Md": f"toy_design(Md=[[{s}, 0], [0, 1]])",
        "Vd": f"toy_design(Vd={s})", "Kv": f"IDAPBCDesign(toy(), sp.eye(2), Q1**2+Q2**2, [[{s}, 0], [0, 1]])",
        "J2": f"toy_design(J2=[[0, {s}], [0, 0]])", "q_e": f"toy_design(q_e=({s}, 0))",
        "constants": f"toy_design(constants=(('b1', {s}),))", "printed": f"toy_design(printed=(('b1', {s}),))",
        "Parameter-value": f"Parameter('a', {s})", "Parameter-name": f"Parameter({s}, 1.0)",
        "as_expr": f"__import__('idapbc.core.symbolic', fromlist=['x']).as_expr({s}, 'x')",
        "as_matrix-deep": f"__import__('idapbc.core.symbolic', fromlist=['x']).as_matrix([[1, [{s}]]], 'x')",
        "gradient": f"__import__('idapbc.core.symbolic', fromlist=['x']).gradient({s}, (Q1, Q2))",
        "Plant-values": f"Plant.of(toyc(), values={{'c1': {s}}})", "Plant-friction": f"Plant.of(toy(), friction={s})",
        "Plant-friction-list": f"Plant.of(toy(), friction=[{s}, 0])",
        "Plant-joint-friction": f"Plant.of(toy(), joint_friction=[{s}, 0])",
        "IDAPBC-model_values": f"IDAPBC(toy_design(), model_values={{'kv': {s}}})",
        "AdaptiveFriction-psi1": f"__import__('idapbc.control.controllers', fromlist=['x']).AdaptiveFriction(acro(), psi1=[[{s}, 0], [0, 0]])",
        "AdaptiveFriction-gamma": f"__import__('idapbc.control.controllers', fromlist=['x']).AdaptiveFriction(acro(), gamma={s})",
        "loads_model-source": f"__import__('idapbc.design.modelfile', fromlist=['x']).loads_model({s})",
        # a system *name*: never evaluated; loading it must be a clean "unknown system" error
        "Scenario-system": f"Scenario(system={s}).load_system()",
    }
    for k, v in strings.items():
        c.append(api("payload/" + k, v))
    misuse = {
        "Plant.of('acrobot')": "Plant.of('acrobot')", "Plant.of(design)": "Plant.of(toy_design())",
        "Plant.of(friction='abc')": "Plant.of(toy(), friction='abc')", "Plant.of(values=[1])": "Plant.of(toy(), values=[1])",
        "Plant.of(friction=[1,2,3])": "Plant.of(toy(), friction=[1.0, 2.0, 3.0])",
        "Plant.of(friction=nan)": "Plant.of(toy(), friction=float('nan'))",
        "simulate_batch-empty-x0s": "idapbc.simulate_batch(Plant.of(toy()), IDAPBC(toy_design()), np.zeros((0, 4)), 1.0)",
        "simulate_batch-wrong-width": "idapbc.simulate_batch(Plant.of(toy()), IDAPBC(toy_design()), np.zeros((3, 5)), 1.0)",
        "simulate_batch-nan-x0": "idapbc.simulate_batch(Plant.of(toy()), IDAPBC(toy_design()), np.full((2, 4), np.nan), 1.0)",
        "simulate_batch-t1-negative": "idapbc.simulate_batch(Plant.of(toy()), IDAPBC(toy_design()), np.zeros((2, 4)), -1.0)",
        "IDAPBC(model_values=[1,2])": "IDAPBC(toy_design(), model_values=[1, 2])",
        "IDAPBC(model_values-unknown)": "IDAPBC(toy_design(), model_values={'nope': 1.0})",
        "IDAPBC('acrobot')": "IDAPBC('acrobot')", "Parameter(5,1.0)": "Parameter(5, 1.0)",
        "Parameter('a b',1)": "Parameter('a b', 1.0)", "Parameter('a',10**400)": "Parameter('a', 10**400)",
        "Parameter('a',True)": "Parameter('a', True)", "Parameter('u1',1)": "toy(parameters=(Parameter('u1', 1.0),))",
        "Parameter('friction',1)": "toy(parameters=(Parameter('friction', 1.0),))",
        "Plant-values-10**400": "Plant.of(toyc(), values={'c1': 10**400})",
        "verify(samples=0)": "toy_design().verify(samples=0)", "verify(samples=2.5)": "toy_design().verify(samples=2.5)",
        "verify(seed='x')": "toy_design().verify(seed='x', samples=4)",
        "MechanicalSystem(q='q1')": "MechanicalSystem('x', 'q1', [[1]], 0, [[1]])",
        "MechanicalSystem(q=5)": "MechanicalSystem('x', 5, [[1]], 0, [[1]])",
        "ragged-M": "toy(M=[[1, 0], [0]])", "complex-M": "toy(M=[[1j, 0], [0, 1]])",
        "nan-M": "toy(M=[[float('nan'), 0], [0, 1]])", "oo-M": "toy(M=[[sp.oo, 0], [0, 1]])",
        "bool-M": "toy(M=[[True, 0], [0, 1]])", "10**400-in-M": "toy(M=[[10**400, 0], [0, 1]])",
        "parameters-str": "toy(parameters=('c1',))", "derived-not-pairs": "toy(derived=(1, 2))",
        "q_e-10**400": "toy_design(q_e=(10**400, 0))", "IDAPBCDesign-system-str": "IDAPBCDesign('acrobot', [[1]], 0, [[1]])",
        "indefinite-M": "toy(M=sp.Matrix([[1, 0], [0, sp.cos(Q1)**2 - sp.Rational(1, 2)]]))",
        "load_model(None)": "__import__('idapbc.design.modelfile', fromlist=['x']).load_model(None)",
        "load_model(dir)": "__import__('idapbc.design.modelfile', fromlist=['x']).load_model('/tmp')",
        "loads_model(bytes)": "__import__('idapbc.design.modelfile', fromlist=['x']).loads_model(b'[system]')",
        "reserved-symbol-t": "MechanicalSystem('x', (sp.Symbol('t', real=True),), [[1]], 0, [[1]])",
        "valid-toy-verify": "toy_design().verify(samples=4)",
    }
    for k, v in misuse.items():
        c.append(api("misuse/" + k, v, "valid" if k.startswith("valid") else "invalid"))
    return c


def all_cases() -> list[Case]:
    cases = modelfile_cases() + path_cases() + cli_cases() + sweep_cases() + api_cases()
    if EXTENDED:
        return cases
    # the default corpus: two cases in three of each class larger than 12 (valid controls always kept)
    out, seen = [], {}
    sizes = {cl: sum(c.cls == cl for c in cases) for cl in {c.cls for c in cases}}
    for c in cases:
        i = seen[c.cls] = seen.get(c.cls, -1) + 1
        if sizes[c.cls] <= 12 or i % 3 != 2 or "valid" in c.name:
            out.append(c)
    return out


# ---------------------------------------------------------------- runner


def _limit():
    resource.setrlimit(resource.RLIMIT_AS, (MEM_LIMIT, MEM_LIMIT))
    os.setsid()


def _launch(step: Step, cwd: Path, k: int = 0):
    cmd = [PY, "-m", "idapbc", *step.argv] if step.argv is not None else [PY, "-c", step.code]
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), JAX_PLATFORMS="cpu", NO_COLOR="1")
    out = open(cwd / f".stdout{k}", "wb")
    err = open(cwd / f".stderr{k}", "wb")
    proc = subprocess.Popen(cmd, cwd=cwd, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=env,
                            preexec_fn=_limit)
    return proc, out, err


def _wait(proc, out, err, cwd: Path, timeout=TIMEOUT):
    t0 = time.time()
    rss = 0
    timed_out = False
    while True:
        pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            rss = ru.ru_maxrss
            rc = os.waitstatus_to_exitcode(status)
            proc.returncode = rc
            break
        if time.time() - t0 > timeout:
            timed_out = True
            os.killpg(proc.pid, signal.SIGKILL)
            _, status, ru = os.wait4(proc.pid, 0)
            rss, rc = ru.ru_maxrss, -9
            proc.returncode = rc
            break
        time.sleep(0.05)
    out.close()
    err.close()
    so = Path(out.name).read_bytes().decode("utf-8", "replace")
    se = Path(err.name).read_bytes().decode("utf-8", "replace")
    return rc, time.time() - t0, rss * 1024, timed_out, so, se


def judge(step: Step, rc, so, se) -> list[str]:
    bad = []
    if ("Traceback" in se or "Traceback" in so) and not step.traceback_ok:
        bad.append("traceback: " + [ln for ln in se.strip().split("\n") if ln.strip()][-1][:160] if se.strip() else "traceback")
    if CONTROL.search(so) or CONTROL.search(se):
        ch = (CONTROL.search(so) or CONTROL.search(se)).group()
        bad.append(f"raw control character {ch!r} in output")
    err_lines = [ln for ln in se.split("\n") if ln.startswith("idapbc: error:")]
    clean_refusal = rc != 0 and len(err_lines) == 1 and "MULTILINE-MESSAGE" not in se
    failed_report = rc == 1 and "FAILED" in so
    if step.expect == "valid":
        if rc != 0:
            bad.append(f"expected exit 0: {(err_lines or [se.strip()[-160:]])[0][:160]}")
    elif step.expect == "invalid":
        if rc == 0:
            bad.append("invalid input exited 0")
        elif not (clean_refusal or failed_report):
            if "MULTILINE-MESSAGE" in se:
                bad.append("error message spans several lines")
            else:
                bad.append(f"no one-line 'idapbc: error:' ({len(err_lines)} such lines)")
    else:  # either
        if rc != 0 and not (clean_refusal or failed_report):
            bad.append(f"neither exit 0 nor a clean refusal (rc={rc})")
    return bad


def run_case(case: Case, keep: bool = False) -> dict:
    d = Path(tempfile.mkdtemp(prefix="hostile-"))
    flags: list[str] = []
    t_total, rss_max, rc_last, note = 0.0, 0, None, case.note
    bg = None
    try:
        for fname, data in case.files.items():
            (d / fname).write_bytes(data if isinstance(data, bytes) else data.encode())
        if case.setup:
            case.setup(d)
        for k, step in enumerate(case.steps):
            if step.before:
                step.before(d)
            if step.background:
                bg = (step, *_launch(step, d, k))
                continue
            proc, out, err = _launch(step, d, k)
            rc, t, rss, to, so, se = _wait(proc, out, err, d)
            t_total += t
            rss_max = max(rss_max, rss)
            rc_last = rc
            if to:
                flags.append(f"hung past {TIMEOUT:.0f} s (killed)")
            else:
                flags += judge(step, rc, so, se)
            if "MemoryError" in se or "Cannot allocate" in se:
                flags.append("hit the 2 GiB address-space limit")
            if step.expect == "invalid" and not flags:
                lines = [ln for ln in se.split("\n") if ln.startswith("idapbc: error:")]
                if lines:
                    note = (note + " | " if note else "") + lines[0][15:95]
                elif "FAILED" in so:
                    note = (note + " | " if note else "") + "verify FAILED"
        if bg is not None:
            step, proc, out, err = bg
            rc, t, rss, to, so, se = _wait(proc, out, err, d)
            rss_max = max(rss_max, rss)
            if to:
                flags.append("background sweep hung")
            elif rc != 0:
                flags.append(f"first (background) sweep exited {rc}")
    except Exception as e:  # harness failure: report it, never hide it
        flags.append(f"harness error: {type(e).__name__}: {e}")
    if (d / "MARKER").exists() or Path("/tmp/MARKER").exists():
        flags.append("MARKER FILE CREATED: a string was executed")
    if rss_max > MEM_LIMIT:
        flags.append(f"peak RSS {rss_max / 2**20:.0f} MB > 2 GiB")
    if not keep:
        for p in d.rglob("*"):
            try:
                if p.is_dir() and not p.is_symlink():
                    os.chmod(p, 0o700)
            except OSError:
                pass
        shutil.rmtree(d, ignore_errors=True)
    return {"cls": case.cls, "name": case.name, "rc": rc_last, "t": t_total, "rss": rss_max,
            "flags": flags, "note": note, "dir": str(d) if keep else ""}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="every 5th case only (a smoke run)")
    ap.add_argument("--only", default="", help="run cases whose class/name contains this text")
    ap.add_argument("--jobs", type=int, default=2, help="parallel cases (default 2)")
    ap.add_argument("--extended", action="store_true", help="the larger corpus (521 cases)")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--keep", action="store_true", help="keep each case's directory")
    ap.add_argument("--json", default="", help="also write every result to this JSON file")
    args = ap.parse_args(argv)
    cases = all_cases()
    if args.only:
        cases = [c for c in cases if args.only in f"{c.cls}/{c.name}"]
    if args.quick:
        cases = cases[::5]
    if args.list:
        for c in cases:
            print(f"{c.cls}/{c.name}  expect={','.join(s.expect for s in c.steps)}")
        print(f"{len(cases)} cases")
        return 0
    print(f"hostile corpus: {len(cases)} cases, {args.jobs} workers, timeout {TIMEOUT:.0f} s, "
          f"RLIMIT_AS {MEM_LIMIT >> 20} MiB, python {sys.version.split()[0]}", flush=True)
    lock = threading.Lock()
    results = []
    t0 = time.time()

    def one(case):
        r = run_case(case, args.keep)
        tag = "FLAG" if r["flags"] else "PASS"
        msg = "; ".join(r["flags"]) if r["flags"] else r["note"]
        msg = CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", msg)
        name = CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", r["name"])
        with lock:
            results.append(r)
            print(f"[{tag}] {r['cls']}/{name} rc={r['rc']} t={r['t']:.1f}s rss={r['rss'] / 2**20:.0f}MB {msg}",
                  flush=True)
        return r

    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(one, cases))
    wall = time.time() - t0
    print("\ntotals per class:")
    classes = sorted({r["cls"] for r in results})
    for cl in classes:
        rs = [r for r in results if r["cls"] == cl]
        nf = sum(bool(r["flags"]) for r in rs)
        print(f"  {cl:28s} {len(rs):4d} cases  {len(rs) - nf:4d} pass  {nf:3d} flag  "
              f"max t={max(r['t'] for r in rs):5.1f}s  max rss={max(r['rss'] for r in rs) / 2**20:5.0f}MB")
    nf = sum(bool(r["flags"]) for r in results)
    top = sorted({r["cls"].split("/")[0] for r in results})
    print("totals per group: " + ", ".join(
        f"{g}: {sum(r['cls'].split('/')[0] == g for r in results)} cases / "
        f"{sum(bool(r['flags']) for r in results if r['cls'].split('/')[0] == g)} flag" for g in top))
    print(f"TOTAL {len(results)} cases: {len(results) - nf} pass, {nf} flag; "
          f"max t={max(r['t'] for r in results):.1f}s, max rss={max(r['rss'] for r in results) / 2**20:.0f}MB, "
          f"hung={sum(any('hung' in f for f in r['flags']) for r in results)}, "
          f"tracebacks={sum(any(f.startswith('traceback') for f in r['flags']) for r in results)}, "
          f"invalid-exit-0={sum(any('exited 0' in f for f in r['flags']) for r in results)}, "
          f"markers={sum(any('MARKER' in f for f in r['flags']) for r in results)}; wall {wall:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
