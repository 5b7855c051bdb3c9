"""Fuzz the shipped problem files with many examples (the nightly-style run).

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

from hypothesis import Phase, find, given, seed, settings  # noqa: E402  (after the path)

from tests.test_fuzz import (  # noqa: E402
    PROBLEM_FILES,
    base_doc,
    check_one,
    describe,
    field_name,
    fuzz_settings,  # noqa: E402
    mutate,
    mutations,
    short,
)


def _nonfinite_value(v) -> bool:
    if isinstance(v, float):
        return not math.isfinite(v)
    if isinstance(v, dict):
        return any(_nonfinite_value(x) for x in v.values())
    if isinstance(v, list):
        return any(_nonfinite_value(x) for x in v)
    return False


def signature(out) -> tuple:
    """What makes two failures the same bug: the kind of fault and where it was raised."""
    where = ""
    if out.exception is not None and out.exception.__traceback__ is not None:
        tb = out.exception.__traceback__
        while tb.tb_next is not None:
            tb = tb.tb_next
        where = f"{Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}"
    return out.problem if not out.problem.startswith("load_problem wrote") else "wrote files", out.exc_type, where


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
            related = (
                named == mutated
                or mutated.startswith(named + ".")
                or named.startswith(mutated + ".")
                or (muts[0].kind == "unknown-key" and named.startswith(mutated))
            )
            if not related:
                record["elsewhere"][(rel, mutated, named)] += 1

    prop()


def minimize(rel: str, sig: tuple, found: list, examples: int):
    """A smaller example failing the same way: what hypothesis shrinks to when it finds the fault
    again from scratch, else the one mutation of ``found`` that fails alone."""
    doc = base_doc(rel)

    def same(muts):
        try:
            mutated = mutate(doc, muts)
        except (KeyError, IndexError, TypeError):  # a mutation inside what another one made
            return False
        out = check_one(mutated, muts, quiet=True)
        return out.status == "failure" and signature(out) == sig

    try:
        muts = find(mutations(doc), same, settings=fuzz_settings(max(examples, 2000)))
    except Exception:  # noqa: BLE001 (hypothesis.errors.NoSuchExample: not found again in the budget)
        muts = next(([m] for m in found if len(found) > 1 and m.path and same([m])), None)
        if muts is None:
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

    import snocp  # noqa: F401  (snocp's gymnasium ids, registered as gymnasium is imported)

    record = {
        "tried": collections.Counter(),
        "loaded": collections.Counter(),
        "rejected": collections.Counter(),
        "failure": collections.Counter(),
        "kinds": collections.Counter(),
        "elsewhere": collections.Counter(),
        "failures": [],
        "time": [],
        "nonfinite": [],
    }
    t0 = time.perf_counter()
    for rel in args.files:
        t = time.perf_counter()
        run_file(rel, args.examples, args.seed, record)
        print(
            f"{rel}: {record['tried'][rel]} tried, {record['loaded'][rel]} loaded, "
            f"{record['rejected'][rel]} rejected with a proper message, {record['failure'][rel]} failures "
            f"({time.perf_counter() - t:.1f} s)",
            flush=True,
        )
    total = {k: sum(record[k].values()) for k in ("tried", "loaded", "rejected", "failure")}
    print(
        f"\ntotal: {total['tried']} mutations tried, {total['loaded']} loaded, {total['rejected']} rejected with "
        f"a proper message, {total['failure']} failures ({time.perf_counter() - t0:.1f} s)"
    )
    print("mutation kinds: " + ", ".join(f"{k} {n}" for k, n in sorted(record["kinds"].items())))
    slow = sorted(record["time"], reverse=True)[:3]
    print("slowest loads: " + "; ".join(f"{s:.2f} s {rel} [{d}]" for s, rel, d in slow))

    if record["elsewhere"]:
        print(
            f"\nrejected naming another field than the one mutated (single mutations; often right, e.g. "
            f"start_high for a missing start_low -- worth a look): {sum(record['elsewhere'].values())}"
        )
        for (rel, mutated, named), n in record["elsewhere"].most_common(25):
            print(f"  {n:5d}  {rel}: mutated {mutated or '<document>'} -> named {named}")

    if record["nonfinite"]:
        print(
            f"\nloaded although the document holds a NaN or an inf (allowed where inf means unbounded, "
            f"e.g. ocp.x_lower; worth a look elsewhere): {len(record['nonfinite'])}"
        )
        fields = collections.Counter(
            (rel, field_name(m.path)) for rel, muts in record["nonfinite"] for m in muts if _nonfinite_value(m.value)
        )
        for (rel, f), n in fields.most_common(25):
            print(f"  {n:5d}  {rel}: {f}")

    failures = record["failures"]
    if not failures:
        print("\nno failures")
        return 0
    print(f"\nfailures ({len(failures)}), one a line: file | mutated path(s) | value(s) | exception type | message")
    for rel, muts, out in failures:
        paths = " + ".join(m.where for m in muts)
        values = " + ".join("<deleted>" if m.kind == "delete" else short(m.value) for m in muts)
        kind = out.exc_type + (" (multi-line)" if out.problem.startswith("multi-line") else "") if out.exc_type else "-"
        msg = out.message if out.problem.startswith(("raised", "multi-line")) else f"{out.problem}: {out.message}"
        print(f"{rel} | {paths} | {values} | {kind} | {msg!r}")
    distinct = collections.OrderedDict()
    for rel, muts, out in failures:
        files, example = distinct.setdefault(signature(out), ([], (rel, muts, out)))
        if rel not in files:
            files.append(rel)
    print(f"\ndistinct failures (fault | exception | raised at): {len(distinct)}")
    for sig, (files, (rel, muts, out)) in distinct.items():
        print(f"- {' | '.join(s for s in sig if s)}  in {', '.join(files)}\n    e.g. {rel}: {describe(muts)}")
        if args.minimize:
            small, small_out = minimize(rel, sig, muts, args.examples)
            if small is not None:
                muts, out = small, small_out
                print(f"    minimal ({rel}): {describe(small)}: {out.exc_type or out.problem}: {out.message!r}")
        if args.tracebacks and out.traceback:
            last = out.traceback.rstrip().splitlines()[-9:]
            print("\n".join("    " + line for line in last))
    return 1


if __name__ == "__main__":
    sys.exit(main())
