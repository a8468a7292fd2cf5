"""Instructions of one ``starcal.quest`` call from Python, 10 stars (valgrind callgrind).

    target/wheel-venv/bin/python benches/python/quest_icount.py

Counts do not depend on the machine's speed or load: the loop of N calls is run under
callgrind with N and with 0 calls (the difference divided by N), beside the same loop calling an
empty two-argument lambda (the interpreter's own cost of a call), and once with collection only
inside the binding (``__pyfunction_quest``). The hash seed is fixed so that the interpreter's
start-up is the same in every run. QUEST's own instructions are ``quest/10`` of
``scripts/icount``.
"""
import os
import re
import subprocess
import sys

N = 200000


def _loop(n, mode):
    import starcal
    from quest_call import _stars

    b, v = _stars()
    f = starcal.quest if mode == "quest" else (lambda x, y: None)
    for _ in range(n):
        f(b, v)


def _count(n, mode, *extra):
    env = dict(os.environ, PYTHONHASHSEED="0")
    out = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", *extra,
                          sys.executable, __file__, "--loop", str(n), mode],
                         capture_output=True, text=True, env=env, check=True)
    m = re.search(r"Collected\s*:\s*(\d+)", out.stderr)
    if not m:
        sys.exit(f"no instruction count in valgrind's output:\n{out.stderr}")
    return int(m.group(1))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--loop"]:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        _loop(int(sys.argv[2]), sys.argv[3])
        sys.exit(0)
    call = (_count(N, "quest") - _count(0, "quest")) / N
    empty = (_count(N, "empty") - _count(0, "empty")) / N
    inside = _count(N, "quest", "--toggle-collect=*__pyfunction_quest*") / N
    print(f"starcal.quest call       {call:.0f} instructions")
    print(f"an empty Python call     {empty:.0f} instructions")
    print(f"difference               {call - empty:.0f} instructions")
    print(f"inside the binding       {inside:.0f} instructions (QUEST's own: quest/10 of scripts/icount)")
