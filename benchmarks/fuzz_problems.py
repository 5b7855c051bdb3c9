"""Fuzz the shipped problem files with many examples (issue 14, item 7; the nightly-style run).

    python benchmarks/fuzz_problems.py --examples 2000

Runs the property of tests/test_fuzz.py (the same mutations and the same judge) on every shipped
problem file without stopping at the first failure, and prints how many mutations were tried, how
many loaded, how many were rejected with a proper one-line message, and every failure (file,
mutated path, value, exception type, message). ``--minimize`` then shrinks one example of each
distinct failure with hypothesis. Exit status 1 if any failure was found.
"""
from __future__ import annotations

import argparse
import collections
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hypothesis import Phase, find, given, seed, settings  # noqa: E402

from tests.test_fuzz import (PROBLEM_FILES, base_doc, check_one, describe, field_name, fuzz_settings,  # noqa: E402
                             mutate, mutations, short, show_path)


def _nonfinite_value(v) -> bool:
    if isinstance(v, float):
        return not math.isfinite(v)
    if isinstance(v, dict):
        return any(_nonfinite_value(x) for x in v.values())
    if isinstance(v, list):
        return any(_nonfinite_value(x) for x in v)
    return False


def signature(rel: str, out) -> tuple:
    """What makes two failures the same bug: the file, the kind of fault and where it was raised."""
    where = ""
    if out.exception is not None and out.exception.__traceback__ is not None:
        tb = out.exception.__traceback__
        while tb.tb_next is not None:
            tb = tb.tb_next
        where = f"{Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}"
    return rel, out.problem if not out.problem.startswith("load_problem wrote") else "wrote files", out.exc_type, where


def run_file(rel: str, examples: int, seed_value: int, record: dict) -> None:
    doc = base_doc(rel)

    @seed(seed_value)
    @settings(fuzz_settings(examples, phases=[Phase.generate], derandomize=False))
    @given(muts=mutations(doc))
    def prop(muts):
        t0 = time.perf_counter()
        out = check_one(mutate(doc, muts), muts, quiet=True)
        record["time"].append((time.perf_counter() - t0, rel, describe(muts)))
        record["tried"][rel] += 1
        record[out.status][rel] += 1
        for m in muts:
            record["kinds"][m.kind.split(":")[0]] += 1
        if out.status == "failure":
            record["failures"].append((rel, muts, out))
        elif out.status == "loaded" and out.nonfinite:
            record["nonfinite"].append((rel, muts))
        elif out.status == "rejected" and len(muts) == 1 and muts[0].path and out.field:
            mutated = field_name(muts[0].path[:-1] if muts[0].kind == "unknown-key" else muts[0].path)
            named = out.field
            related = (named == mutated or mutated.startswith(named + ".") or named.startswith(mutated + ".")
                       or (muts[0].kind == "unknown-key" and named.startswith(mutated)))
            if not related:
                record["elsewhere"][(rel, mutated, named)] += 1
    prop()


def minimize(rel: str, sig: tuple, examples: int):
    """The smallest mutation list hypothesis finds that fails the same way."""
    doc = base_doc(rel)

    def same(muts):
        out = check_one(mutate(doc, muts), muts, quiet=True)
        return out.status == "failure" and signature(rel, out) == sig
    try:
        muts = find(mutations(doc), same, settings=settings(max_examples=max(examples, 500), database=None,
                                                            deadline=None, derandomize=True))
    except Exception:   # noqa: BLE001 (hypothesis.errors.NoSuchExample: not found again in the budget)
        return None, None
    return muts, check_one(mutate(doc, muts), muts, quiet=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=2000, help="mutations tried per problem file (default 2000)")
    ap.add_argument("--seed", type=int, default=0, help="hypothesis seed (the same seed tries the same mutations)")
    ap.add_argument("--files", nargs="*", default=list(PROBLEM_FILES), help="problem files, relative to the repository")
    ap.add_argument("--minimize", action="store_true", help="shrink one example of each distinct failure")
    ap.add_argument("--tracebacks", action="store_true", help="print the last frames of each distinct failure")
    args = ap.parse_args(argv)

    import snocp  # noqa: F401  (registers the envs)

    record = {"tried": collections.Counter(), "loaded": collections.Counter(), "rejected": collections.Counter(),
              "failure": collections.Counter(), "kinds": collections.Counter(), "elsewhere": collections.Counter(),
              "failures": [], "time": [], "nonfinite": []}
    t0 = time.perf_counter()
    for rel in args.files:
        t = time.perf_counter()
        run_file(rel, args.examples, args.seed, record)
        print(f"{rel}: {record['tried'][rel]} tried, {record['loaded'][rel]} loaded, "
              f"{record['rejected'][rel]} rejected with a proper message, {record['failure'][rel]} failures "
              f"({time.perf_counter() - t:.1f} s)", flush=True)
    total = {k: sum(record[k].values()) for k in ("tried", "loaded", "rejected", "failure")}
    print(f"\ntotal: {total['tried']} mutations tried, {total['loaded']} loaded, {total['rejected']} rejected with "
          f"a proper message, {total['failure']} failures ({time.perf_counter() - t0:.1f} s)")
    print("mutation kinds: " + ", ".join(f"{k} {n}" for k, n in sorted(record["kinds"].items())))
    slow = sorted(record["time"], reverse=True)[:3]
    print("slowest loads: " + "; ".join(f"{s:.2f} s {rel} [{d}]" for s, rel, d in slow))

    if record["elsewhere"]:
        print(f"\nrejected naming another field than the one mutated (single mutations; often right, e.g. "
              f"start_high for a missing start_low -- worth a look): {sum(record['elsewhere'].values())}")
        for (rel, mutated, named), n in record["elsewhere"].most_common(25):
            print(f"  {n:5d}  {rel}: mutated {mutated or '<document>'} -> named {named}")

    if record["nonfinite"]:
        print(f"\nloaded although the document holds a NaN or an inf (allowed where inf means unbounded, "
              f"e.g. ocp.x_lower; worth a look elsewhere): {len(record['nonfinite'])}")
        fields = collections.Counter((rel, field_name(m.path)) for rel, muts in record["nonfinite"] for m in muts
                                     if _nonfinite_value(m.value))
        for (rel, f), n in fields.most_common(25):
            print(f"  {n:5d}  {rel}: {f}")

    failures = record["failures"]
    if not failures:
        print("\nno failures")
        return 0
    print(f"\nfailures ({len(failures)}): file | mutated path | value | exception type | message")
    for rel, muts, out in failures:
        for i, m in enumerate(muts):
            lead = f"{rel} | " if i == 0 else " " * len(rel) + " + "
            value = "<deleted>" if m.kind == "delete" else short(m.value)
            tail = f" | {out.exc_type or '-'} | {out.problem}: {out.message!r}" if i == len(muts) - 1 else ""
            print(f"{lead}{show_path(m.path)} | {value}{tail}")
    distinct = collections.OrderedDict()
    for rel, muts, out in failures:
        distinct.setdefault(signature(rel, out), (muts, out))
    print(f"\ndistinct failures (file, fault, exception, raised at): {len(distinct)}")
    for sig, (muts, out) in distinct.items():
        print(f"- {' | '.join(s for s in sig if s)}  e.g. {describe(muts)}")
        if args.minimize:
            small, small_out = minimize(sig[0], sig, args.examples)
            if small is not None:
                muts, out = small, small_out
                print(f"    minimal: {describe(small)}: {out.exc_type or out.problem}: {out.message!r}")
        if args.tracebacks and out.traceback:
            last = out.traceback.rstrip().splitlines()[-9:]
            print("\n".join("    " + line for line in last))
    return 1


if __name__ == "__main__":
    sys.exit(main())
