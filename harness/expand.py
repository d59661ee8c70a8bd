"""Combinatorial expansion of a scenario into cases.

* ``full``: the product of all axes, in file order, minus constrained cases.
* ``pairwise`` / ``{nwise: K}``: a covering array of strength K built with
  IPOG (Lei et al., "IPOG: A General Strategy for T-Way Software Testing",
  ECBS 2007, doi:10.1109/ECBS.2007.47), extended with constraint handling:
  every K-tuple of axis values that some allowed case contains appears in at
  least one case, and every case is allowed.
* ``{random: N}``: N distinct allowed combinations drawn with the campaign
  seed.

Every combination is repeated ``repeats`` times.  A case id is a short SHA-256
of the canonical JSON of the resolved parameters and the repeat index, so it is
the same on every machine and Python hash seed and does not change when axes
are reordered in the file.  Each case's seed derives from the campaign seed and
the case id through :class:`numpy.random.SeedSequence`; :func:`stream_rng`
gives independent named streams per case.  No global RNG is used anywhere.
"""

from __future__ import annotations

import gc
import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
from numpy.random.bit_generator import ISpawnableSeedSequence

from railcert.harness.errors import Issue, Loc, RailcertError, raise_issues

if TYPE_CHECKING:
    from railcert.harness.scenario import ScenarioSpec
    from railcert.harness.scenario.model import ExpectRule, WorldSpec

__all__ = ["Case", "ResolvedCase", "resolve_case", "CaseSelectionError", "find_case", "canonical_json", "json_safe", "case_id_for", "case_seed", "stream_rng", "combinations", "expand",
           "covering_array", "CASE_ID_LENGTH", "CaseCount", "count_cases", "case_seeds", "BALLAST_STREAM",
           "ballast_rng"]

#: Hex digits of a case id: 48 bits, so a million cases collide with probability below 2e-3;
#: expansion checks for collisions anyway.
CASE_ID_LENGTH = 12


@dataclass(frozen=True)
class Case:
    """One concrete run: a parameter assignment and a repeat index."""

    case_id: str
    campaign: str
    scenario: str                    #: the scenario file as given
    params: Mapping[str, Any]        #: every parameter, resolved (defaults and axis values)
    repeat: int
    seed: int
    requirements: tuple[str, ...]
    axis_indices: Mapping[str, int] = field(repr=False, compare=False)  #: value index per axis

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict; non-finite numbers become the YAML spellings ``".inf"``, ``"-.inf"``, ``".nan"``."""
        return {"case_id": self.case_id, "campaign": self.campaign, "scenario": self.scenario,
                "repeat": self.repeat, "seed": self.seed, "requirements": list(self.requirements),
                "params": json_safe(dict(self.params))}

    def rng(self, stream: str) -> np.random.Generator:
        """The case's random generator for the named stream (e.g. ``"lidar.roof_lidar.noise"``)."""
        return stream_rng(self.seed, stream)


@dataclass(frozen=True)
class ResolvedCase:
    """A case with its world and expect rules resolved from the scenario's templates, once.

    Everything downstream of expansion (the runner, its drivers, the result
    row) reads the case through this instead of resolving the templates again.
    """

    case: Case
    world: WorldSpec                  #: the case's world, every ``${parameter}`` substituted
    expect: tuple[ExpectRule, ...]    #: the scenario's expect rules for this case

    @property
    def case_id(self) -> str:
        """The case's id (:attr:`Case.case_id`)."""
        return self.case.case_id

    @property
    def seed(self) -> int:
        """The case's seed (:attr:`Case.seed`), root of its named random streams."""
        return self.case.seed

    @property
    def requirements(self) -> tuple[str, ...]:
        """The requirement ids the case's expect rules verify (:attr:`Case.requirements`)."""
        return self.case.requirements


def resolve_case(spec: ScenarioSpec, case: Case) -> ResolvedCase:
    """Resolve ``case`` of ``spec`` (its axis values in the world and expect templates).

    Raises
    ------
    railcert.harness.errors.ScenarioError
        The case's world or expect rules do not resolve (the issues name the
        file, line and field).
    """
    resolved = spec.resolve(case.axis_indices)
    return ResolvedCase(case=case, world=resolved.world, expect=tuple(resolved.expect))


# --- canonical form, ids and seeds -------------------------------------------

def _canonical_value(value: Any) -> Any:
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if math.isnan(value):
            return {"float": "nan"}
        if math.isinf(value):
            return {"float": "inf" if value > 0 else "-inf"}
        # 40 and 40.0 are the same parameter value and give the same id
        return int(value) if value.is_integer() and abs(value) < 2**53 else value
    if isinstance(value, Mapping):
        return {str(key): _canonical_value(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical_value(item) for item in value]
    raise TypeError(f"not a scenario value: {value!r}")


def json_safe(value: Any) -> Any:
    """A JSON-ready copy: non-finite floats become the YAML spellings ``".inf"``, ``"-.inf"``, ``".nan"``."""
    if isinstance(value, float) and not math.isfinite(value):
        return ".nan" if math.isnan(value) else (".inf" if value > 0 else "-.inf")
    if isinstance(value, Mapping):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    return value


def canonical_json(value: Any) -> str:
    """Canonical JSON: sorted keys, no spaces, integral floats as ints, shortest float repr."""
    return json.dumps(_canonical_value(value), sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)


def case_id_for(params: Mapping[str, Any], repeat: int) -> str:
    digest = hashlib.sha256(canonical_json({"params": params, "repeat": repeat}).encode("ascii")).hexdigest()
    return digest[:CASE_ID_LENGTH]


def _words(text: str) -> tuple[int, ...]:
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return tuple(int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4))


def case_seed(campaign_seed: int, case_id: str) -> int:
    """63-bit seed of a case from the campaign seed and the case id (SeedSequence)."""
    sequence = np.random.SeedSequence(entropy=campaign_seed, spawn_key=_words("case:" + case_id))
    low, high = sequence.generate_state(2, dtype=np.uint32)
    return int((int(high) << 32 | int(low)) & (2**63 - 1))


# numpy.random.SeedSequence's hash constants (numpy/random/bit_generator.pyx, after M. E. O'Neill's seed_seq_fe)
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_MULT_L, _MIX_MULT_R, _XSHIFT = 0xCA01F9DD, 0x4973F715, 16
_POOL_SIZE = 4
_MASK32 = 0xFFFFFFFF


def _int_words(value: int) -> list[int]:
    """SeedSequence's split of a non-negative int into 32-bit words, least significant first (0 is one word)."""
    words = [value & _MASK32] if value == 0 else []
    while value > 0:
        words.append(value & _MASK32)
        value >>= 32
    return words


def case_seeds(campaign_seed: int, case_ids: Sequence[str]) -> list[int]:
    """:func:`case_seed` of many case ids at once: the same numbers, computed column-wise in numpy.

    ``SeedSequence(entropy=campaign_seed, spawn_key=_words("case:" + id))`` followed by
    ``generate_state(2)`` is a fixed sequence of 32-bit multiply-xorshift steps
    whose constants do not depend on the data, so every case goes through the
    same steps and one numpy operation does each step for all of them; a
    million cases take about a second instead of about 25.
    """
    count = len(case_ids)
    if count == 0:
        return []
    run = _int_words(int(campaign_seed))
    run += [0] * (_POOL_SIZE - len(run))  # SeedSequence pads the entropy to the pool size when there is a spawn key
    # _words of every id: the first 16 bytes of each SHA-256 digest as four little-endian 32-bit words
    digests = b"".join(hashlib.sha256(("case:" + case_id).encode("utf-8")).digest()[:16] for case_id in case_ids)
    keys = np.frombuffer(digests, dtype="<u4").reshape(count, 4).astype(np.uint32).T
    entropy = [np.full(count, word, dtype=np.uint32) for word in run] + list(keys)
    hash_const = _INIT_A

    def hashmix(value):
        nonlocal hash_const
        value = value ^ np.uint32(hash_const)
        hash_const = (hash_const * _MULT_A) & _MASK32
        value = value * np.uint32(hash_const)
        return value ^ (value >> np.uint32(_XSHIFT))

    def mix(x, y):
        result = np.uint32(_MIX_MULT_L) * x - np.uint32(_MIX_MULT_R) * y
        return result ^ (result >> np.uint32(_XSHIFT))

    with np.errstate(over="ignore"):
        pool = [hashmix(entropy[i]) for i in range(_POOL_SIZE)]
        for source in range(_POOL_SIZE):
            for target in range(_POOL_SIZE):
                if source != target:
                    pool[target] = mix(pool[target], hashmix(pool[source]))
        for source in range(_POOL_SIZE, len(entropy)):
            for target in range(_POOL_SIZE):
                pool[target] = mix(pool[target], hashmix(entropy[source]))
        state = []
        hash_const = _INIT_B
        for word in range(2):
            value = pool[word % _POOL_SIZE] ^ np.uint32(hash_const)
            hash_const = (hash_const * _MULT_B) & _MASK32
            value = value * np.uint32(hash_const)
            state.append(value ^ (value >> np.uint32(_XSHIFT)))
    seeds = ((state[1].astype(np.uint64) << np.uint64(32)) | state[0].astype(np.uint64)) & np.uint64(2**63 - 1)
    return seeds.tolist()


def stream_rng(seed: int, stream: str) -> np.random.Generator:
    """An independent generator for a named random stream of a case (or campaign) seed.

    The stream is ``PCG64(SeedSequence(entropy=seed, spawn_key=_words(stream)))``: its state, its draws,
    its jumps and its children (``Generator.spawn``) are that generator's, bit for bit.

    Notes
    -----
    A LiDAR frame makes two streams (``sensor/<name>/noise@<t>``, ``sensor/<name>/failures@<t>``), so
    their derivation is part of every frame's serial set-up (issue 15).  The generator's seed sequence is
    a :class:`_StreamSeed`: the four 64-bit words PCG64 seeds itself from are ``SeedSequence``'s own
    hash (:func:`_stream_seed_words`: the pool mixed from the seed's words, padded to the pool size, and
    the spawn key's, then ``generate_state``), computed with Python ints, the seed's part once per seed;
    anything else asked of the sequence (``spawn``, its ``entropy``, ``spawn_key``, ``state``, a pickle)
    goes to the ``SeedSequence`` itself, made on first use.  That halves the cost of a stream right after
    a frame's kernels, when numpy's seeding code is out of the caches (~160 -> ~115 us on the 2-core test VM).
    ``harness/tests/test_streams_derivation.py`` checks states, draws, jumps and spawned children
    against the direct construction, and recorded draws.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0 or not isinstance(stream, str):
        # numpy's own checks and messages (a negative or non-integer seed)
        return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy=seed, spawn_key=_words(stream))))
    return np.random.Generator(np.random.PCG64(_StreamSeed(int(seed), stream)))


#: The one campaign-level stream a world draws from (of the campaign's ``seed``, not a case's): the ballast's
#: stone-scale roughness.  Every case of a campaign on the same track section has the same ballast, as a real
#: test site does, so the whole static world is built once per worker process, and its acceleration structure
#: too where the case's own objects are small beside it (issue 15; :func:`railcert.harness.world.world.build_world`'s
#: ``ballast_rng``, ``railcert.sensors.engines.mitsuba_engine.MAX_OWN_FRACTION``).  The case's own ``world``
#: stream still draws the terrain's waves, the trees and the objects.
BALLAST_STREAM = "world/ballast"


def ballast_rng(campaign_seed: int) -> np.random.Generator:
    """A fresh generator of the campaign's ballast stream (:data:`BALLAST_STREAM` of ``campaign_seed``)."""
    return stream_rng(campaign_seed, BALLAST_STREAM)


@lru_cache(maxsize=4096)
def _seed_pool(seed: int) -> tuple[tuple[int, ...], int]:
    """``SeedSequence``'s pool after the seed's words (padded to the pool size), and its hash constant then.

    numpy's ``SeedSequence.mix_entropy`` over the run entropy alone (``get_assembled_entropy`` pads it
    to :data:`_POOL_SIZE` words because a spawn key follows): the first pool-size words hashed into the
    pool, every pool word mixed into every other, then any further seed word mixed into each pool word.
    """
    run = _int_words(seed)
    run += [0] * (_POOL_SIZE - len(run))
    hash_const = _INIT_A
    pool = []
    for word in run[:_POOL_SIZE]:
        value = ((word ^ hash_const) * ((hash_const * _MULT_A) & _MASK32)) & _MASK32
        hash_const = (hash_const * _MULT_A) & _MASK32
        pool.append(value ^ (value >> _XSHIFT))
    sources = [(src, None) for src in range(_POOL_SIZE)] + [(None, word) for word in run[_POOL_SIZE:]]
    for src, word in sources:
        for dst in range(_POOL_SIZE):
            if src == dst:
                continue
            value = pool[src] if word is None else word
            value = ((value ^ hash_const) * ((hash_const * _MULT_A) & _MASK32)) & _MASK32
            hash_const = (hash_const * _MULT_A) & _MASK32
            mixed = (_MIX_MULT_L * pool[dst] - _MIX_MULT_R * (value ^ (value >> _XSHIFT))) & _MASK32
            pool[dst] = mixed ^ (mixed >> _XSHIFT)
    return tuple(pool), hash_const


def _stream_seed_words(seed: int, key: Sequence[int]) -> list[int]:
    """``SeedSequence(entropy=seed, spawn_key=key).generate_state(4, np.uint64)`` as Python ints (numpy's hash).

    The key's words are mixed into each word of the seed's pool (:func:`_seed_pool`), then eight 32-bit
    words are drawn (``generate_state``: word ``i`` hashes pool word ``i mod 4`` with the B constants)
    and paired little-endian into four 64-bit words.
    """
    pool, hash_const = _seed_pool(seed)
    pool = list(pool)
    for word in key:
        for dst in range(_POOL_SIZE):
            value = ((word ^ hash_const) * ((hash_const * _MULT_A) & _MASK32)) & _MASK32
            hash_const = (hash_const * _MULT_A) & _MASK32
            mixed = (_MIX_MULT_L * pool[dst] - _MIX_MULT_R * (value ^ (value >> _XSHIFT))) & _MASK32
            pool[dst] = mixed ^ (mixed >> _XSHIFT)
    state = []
    hash_const = _INIT_B
    for index in range(2 * _POOL_SIZE):
        hash_const_next = (hash_const * _MULT_B) & _MASK32
        value = ((pool[index % _POOL_SIZE] ^ hash_const) * hash_const_next) & _MASK32
        hash_const = hash_const_next
        state.append(value ^ (value >> _XSHIFT))
    return [state[2 * i] | (state[2 * i + 1] << 32) for i in range(_POOL_SIZE)]


class _StreamSeed(ISpawnableSeedSequence):
    """The seed sequence of a named stream (:func:`stream_rng`): PCG64's seed words computed in Python, the
    rest of ``SeedSequence(entropy=seed, spawn_key=_words(stream))`` made when first asked for."""

    def __init__(self, seed: int, stream: str) -> None:
        self._seed, self._key = seed, _words(stream)
        self._sequence: np.random.SeedSequence | None = None

    def _real(self) -> np.random.SeedSequence:
        if self._sequence is None:
            self._sequence = np.random.SeedSequence(entropy=self._seed, spawn_key=self._key)
        return self._sequence

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> np.ndarray:
        if self._sequence is None and n_words == 4 and np.dtype(dtype) == np.uint64:  # what PCG64 asks for
            return np.array(_stream_seed_words(self._seed, self._key), dtype=np.uint64)
        return self._real().generate_state(n_words, dtype)

    def spawn(self, n_children: int) -> list[np.random.SeedSequence]:
        return self._real().spawn(n_children)

    entropy = property(lambda self: self._real().entropy)
    spawn_key = property(lambda self: self._real().spawn_key)
    pool_size = property(lambda self: self._real().pool_size)
    n_children_spawned = property(lambda self: self._real().n_children_spawned)
    state = property(lambda self: self._real().state)
    pool = property(lambda self: self._real().pool)

    def __repr__(self) -> str:
        return repr(self._real())

    def __reduce__(self):
        return self._real().__reduce__()  # a pickle holds the SeedSequence itself


# --- constraints ---------------------------------------------------------------

class _Constraints:
    """Evaluates exclude and when/then constraints on (partial) assignments of value indices."""

    def __init__(self, constraints, axis_position: Mapping[str, int], sizes: Sequence[int]):
        self.sizes = tuple(sizes)
        self.rules = []
        for constraint in constraints:
            when = tuple((axis_position[m.axis], m.indices) for m in constraint.when)
            then = tuple((axis_position[m.axis], m.indices) for m in constraint.then)
            self.rules.append((when, then, tuple(sorted({a for a, _ in when + then}))))
        self._completable = lru_cache(maxsize=200_000)(self._search)

    def violated(self, row: Sequence[int | None]) -> bool:
        """True if a constraint whose axes are all assigned fails."""
        for when, then, axes in self.rules:
            if any(row[a] is None for a in axes):
                continue
            if all(row[a] in indices for a, indices in when):
                if not then or not all(row[a] in indices for a, indices in then):
                    return True
        return False

    def allowed(self, row: Sequence[int]) -> bool:
        return not self.violated(row)

    def completable(self, row: Sequence[int | None]) -> bool:
        """True if the unassigned entries can be filled to give an allowed case."""
        if not self.rules:
            return True
        return self._completable(tuple(row))

    def _search(self, row: tuple[int | None, ...]) -> bool:
        if self.violated(row):
            return False
        try:
            position = row.index(None)
        except ValueError:
            return True
        for value in range(self.sizes[position]):
            candidate = row[:position] + (value,) + row[position + 1:]
            if self._completable(candidate):
                return True
        return False

    def fill(self, row: Sequence[int | None]) -> tuple[int, ...]:
        """Fill unassigned entries with the smallest values that keep the row completable."""
        current = list(row)
        for position, value in enumerate(current):
            if value is None:
                for candidate in range(self.sizes[position]):
                    current[position] = candidate
                    if self.completable(current):
                        break
        return tuple(current)  # type: ignore[arg-type]


# --- covering arrays (IPOG) ----------------------------------------------------

def covering_array(sizes: Sequence[int], strength: int, constraints: _Constraints | None = None
                   ) -> list[tuple[int, ...]]:
    """Rows of value indices covering every allowed ``strength``-tuple at least once.

    Parameters
    ----------
    sizes : sequence of int
        Number of values per axis.
    strength : int
        Interaction strength t (2 for pairwise).  ``t >= len(sizes)`` gives the
        full (constrained) product.
    constraints : optional
        Rows are always allowed; tuples no allowed row can contain are not required.

    Notes
    -----
    IPOG (Lei et al. 2007): start with all t-tuples of the first t axes (largest
    first), then add one axis at a time — horizontal growth picks, per row, the
    value covering most uncovered tuples; vertical growth adds rows (with
    don't-care entries) for what remains.  Deterministic: ties go to the
    smallest value index.
    """
    n = len(sizes)
    checks = constraints if constraints is not None else _Constraints((), {}, sizes)
    if n == 0:
        return [()]
    if strength >= n:
        return [row for row in itertools.product(*(range(s) for s in sizes)) if checks.allowed(row)]
    return _Ipog(sizes, strength, checks).rows()


#: A t-tuple to cover: (the t - 1 earlier axes, their values and the new axis's value), axes in IPOG order.
_Tuple = tuple[tuple[int, ...], tuple[int, ...]]


class _Ipog:
    """IPOG's state (:func:`covering_array`): the rows so far, axes in IPOG order (largest first)."""

    def __init__(self, sizes: Sequence[int], strength: int, checks: _Constraints):
        self.n, self.strength, self.checks = len(sizes), strength, checks
        self.order = sorted(range(self.n), key=lambda axis: (-sizes[axis], axis))
        self.sizes = [sizes[axis] for axis in self.order]
        self.table: list[list[int | None]] = []
        for head in itertools.product(*(range(s) for s in self.sizes[:strength])):
            row = list(head) + [None] * (self.n - strength)
            if self._ok(row):
                self.table.append(row)

    def _to_original(self, row_in_order: list[int | None]) -> list[int | None]:
        row: list[int | None] = [None] * self.n
        for position, value in enumerate(row_in_order):
            row[self.order[position]] = value
        return row

    def _ok(self, row_in_order: list[int | None]) -> bool:
        return self.checks.completable(self._to_original(row_in_order))

    def rows(self) -> list[tuple[int, ...]]:
        """Add the axes one at a time; the distinct completed rows, axes in the original order."""
        for k in range(self.strength, self.n):
            subsets = list(itertools.combinations(range(k), self.strength - 1))
            uncovered = self._uncovered(k, subsets)
            self._grow_horizontally(k, subsets, uncovered)
            self._grow_vertically(k, uncovered)
        result = []
        seen = set()
        for row in self.table:
            filled = self.checks.fill(self._to_original(row))
            if filled not in seen:
                seen.add(filled)
                result.append(filled)
        return result

    def _uncovered(self, k: int, subsets: list[tuple[int, ...]]) -> set[_Tuple]:
        """The t-tuples with axis ``k`` that some allowed row can contain."""
        uncovered: set[_Tuple] = set()
        for subset in subsets:
            for values in itertools.product(*(range(self.sizes[a]) for a in subset)):
                for v in range(self.sizes[k]):
                    probe: list[int | None] = [None] * self.n
                    for a, value in zip(subset, values):
                        probe[a] = value
                    probe[k] = v
                    if self._ok(probe):
                        uncovered.add((subset, tuple(values) + (v,)))
        return uncovered

    def _grow_horizontally(self, k: int, subsets: list[tuple[int, ...]], uncovered: set[_Tuple]) -> None:
        """Give every row the value of axis ``k`` that covers most uncovered tuples (ties: the smallest)."""
        for row in self.table:
            best_v, best_cover = None, None
            for v in range(self.sizes[k]):
                row[k] = v
                if not self._ok(row):
                    continue
                cover = self._gains(row, v, subsets, uncovered)
                if best_cover is None or len(cover) > len(best_cover):
                    best_v, best_cover = v, cover
            # None: no value keeps this row allowed yet; a don't-care for vertical growth
            row[k] = best_v
            if best_cover:
                uncovered.difference_update(best_cover)

    @staticmethod
    def _gains(row: list[int | None], v: int, subsets: list[tuple[int, ...]],
               uncovered: set[_Tuple]) -> list[_Tuple]:
        """The uncovered tuples ``row`` would cover with value ``v`` on the new axis."""
        covered = []
        for subset in subsets:
            values = tuple(row[a] for a in subset)
            if None in values:
                continue
            key = (subset, values + (v,))
            if key in uncovered:
                covered.append(key)
        return covered

    def _grow_vertically(self, k: int, uncovered: set[_Tuple]) -> None:
        """Place each tuple still uncovered in the first row whose don't-cares allow it, else in a new row."""
        for subset, values in sorted(uncovered):
            axes = subset + (k,)
            placed = False
            for row in self.table:
                if all(row[a] is None or row[a] == value for a, value in zip(axes, values)):
                    trial = list(row)
                    for a, value in zip(axes, values):
                        trial[a] = value
                    if self._ok(trial):
                        row[:] = trial
                        placed = True
                        break
            if not placed:
                row = [None] * self.n
                for a, value in zip(axes, values):
                    row[a] = value
                self.table.append(row)


# --- the full product, counted and listed in numpy -------------------------------
#
# A full expansion is the product of the axes minus what the constraints exclude.  Axes that no
# constraint names multiply; axes that constraints tie together form components, and only a
# component's own product is enumerated (in chunks of flat indices, vectorised), so a million-case
# campaign is counted without building a million Python tuples, and a huge product whose
# constraints touch two small axes is counted exactly.

#: Most combinations of one component of constrained axes that are enumerated to count its allowed ones.
ENUMERATION_LIMIT = 1 << 26
_CHUNK = 1 << 20


def _rule_tables(spec, sizes: Sequence[int]):
    """Each constraint as (when, then) lists of (axis position, bool table over the axis's values)."""
    position = {axis.name: index for index, axis in enumerate(spec.axes)}
    rules = []
    for constraint in spec.constraints:
        parts = []
        for matchers in (constraint.when, constraint.then):
            part = []
            for matcher in matchers:
                table = np.zeros(sizes[position[matcher.axis]], dtype=bool)
                table[sorted(matcher.indices)] = True
                part.append((position[matcher.axis], table))
            parts.append(tuple(part))
        rules.append(tuple(parts))
    return rules


def _components(sizes: Sequence[int], rules) -> list[tuple[tuple[int, ...], list]]:
    """Groups of axes tied by constraints, each with its constraints (every axis in some group)."""
    parent = list(range(len(sizes)))

    def root(axis: int) -> int:
        while parent[axis] != axis:
            parent[axis] = parent[parent[axis]]
            axis = parent[axis]
        return axis

    for when, then in rules:
        axes = [axis for axis, _ in when + then]
        for axis in axes[1:]:
            parent[root(axis)] = root(axes[0])
    groups: dict[int, list[int]] = {}
    for axis in range(len(sizes)):
        groups.setdefault(root(axis), []).append(axis)
    return [(tuple(axes), [rule for rule in rules if root((rule[0] + rule[1])[0][0]) == root(axes[0])])
            for axes in sorted(groups.values())]


def _allowed_flat(axes: tuple[int, ...], sizes: Sequence[int], rules, *, count_only: bool):
    """Allowed combinations of one component: their count, or their flat indices in C order (int64)."""
    shape = tuple(sizes[axis] for axis in axes)
    local = {axis: index for index, axis in enumerate(axes)}
    total = math.prod(shape)
    counted = 0
    found = []
    for start in range(0, total, _CHUNK):
        flat = np.arange(start, min(start + _CHUNK, total), dtype=np.int64)
        digits = np.unravel_index(flat, shape) if shape else ()
        allowed = np.ones(len(flat), dtype=bool)
        for when, then in rules:
            # as _Constraints.violated on a full row: every when matches and (exclusion or some then fails)
            violated = np.ones(len(flat), dtype=bool)
            for axis, table in when:
                violated &= table[digits[local[axis]]]
            if then:
                satisfied = np.ones(len(flat), dtype=bool)
                for axis, table in then:
                    satisfied &= table[digits[local[axis]]]
                violated &= ~satisfied
            allowed &= ~violated
        if count_only:
            counted += int(np.count_nonzero(allowed))
        else:
            found.append(flat[allowed])
    if count_only:
        return counted
    return np.concatenate(found) if found else np.zeros(0, dtype=np.int64)


def _too_coupled(spec, axes: tuple[int, ...], sizes: Sequence[int]) -> None:
    names = ", ".join(spec.axes[axis].name for axis in axes)
    _expansion_error(spec, f"the constraints tie the axes {names} together, {math.prod(sizes[a] for a in axes)} "
                           f"combinations, more than the {ENUMERATION_LIMIT} railcert enumerates to apply them; "
                           "split the campaign or use expand: pairwise or {random: N}")


def _full_count(spec, sizes: Sequence[int], rules) -> int:
    """Exact number of allowed combinations of the full product, without listing them."""
    count = 1
    for axes, component_rules in _components(sizes, rules):
        size = math.prod(sizes[axis] for axis in axes)
        if not component_rules:
            count *= size
            continue
        if size > ENUMERATION_LIMIT:
            _too_coupled(spec, axes, sizes)
        count *= _allowed_flat(axes, sizes, component_rules, count_only=True)
    return count


def _full_rows(sizes: Sequence[int], rules) -> np.ndarray:
    """Allowed combinations of the full product, shape (N, axes), in ``itertools.product`` order."""
    if not sizes:
        return np.zeros((1, 0), dtype=np.int64)
    parts = []
    for axes, component_rules in _components(sizes, rules):
        shape = tuple(sizes[axis] for axis in axes)
        flat = _allowed_flat(axes, sizes, component_rules, count_only=False) if component_rules else \
            np.arange(math.prod(shape), dtype=np.int64)
        parts.append((axes, np.stack(np.unravel_index(flat, shape), axis=1)))
    picks = np.unravel_index(np.arange(math.prod(len(rows) for _, rows in parts), dtype=np.int64),
                             tuple(len(rows) for _, rows in parts))
    table = np.empty((len(picks[0]), len(sizes)), dtype=np.int64)
    for (axes, rows), pick in zip(parts, picks):
        table[:, list(axes)] = rows[pick]
    # lexicographic by axis 0, then axis 1, ...: the order itertools.product gives
    return table[np.lexsort(table.T[::-1])] if len(parts) > 1 else table


def _as_tuples(table: np.ndarray) -> list[tuple[int, ...]]:
    return list(map(tuple, table.tolist()))


# --- expansion -------------------------------------------------------------------

def _expansion_error(spec, message: str) -> None:
    raise_issues([Issue(Loc(spec.path, 1, 1), "", message, kind="expansion")])


def _refuse_searched(spec) -> None:
    """A continuous range or ``expand: {search: ...}`` is searched (``railcert search``), never enumerated."""
    command = f"railcert search {spec.path} --requirement REQ --budget N"
    for axis in spec.axes:
        if axis.continuous is not None:
            raise_issues([Issue(axis.loc or Loc(spec.path, 1, 1), f"vary.{axis.name}",
                                f"is a continuous range {axis.continuous}: it is searched, not enumerated; run "
                                f"'{command}', or give it a step ({{from, to, step}}) to expand it",
                                kind="expansion")])
    if spec.expand.kind == "search":
        raise_issues([Issue(spec.expand.loc or Loc(spec.path, 1, 1), "expand",
                            f"is {{search: ...}}: the file's cases are chosen by a search; run 'railcert search "
                            f"{spec.path}', or write expand: full, pairwise, {{nwise: K}} or {{random: N}}",
                            kind="expansion")])


def _check_full_count(spec, sizes: Sequence[int], product: int) -> int:
    """The exact number of combinations a full expansion leaves; raises above ``spec.max_cases``."""
    if not spec.constraints:
        allowed = product
    else:
        allowed = _full_count(spec, sizes, _rule_tables(spec, sizes))
    if allowed * spec.repeats > spec.max_cases:
        if allowed == product:
            _expansion_error(spec, f"the full expansion has {product} combinations × {spec.repeats} repeats = "
                                   f"{product * spec.repeats} cases (before exclusions), more than max_cases="
                                   f"{spec.max_cases}; use expand: pairwise or {{random: N}}, or raise --max-cases")
        _expansion_error(spec, f"the full expansion has {allowed} combinations after the exclusions (of {product}) "
                               f"× {spec.repeats} repeats = {allowed * spec.repeats} cases, more than max_cases="
                               f"{spec.max_cases}; use expand: pairwise or {{random: N}}, or raise --max-cases")
    return allowed


@dataclass(frozen=True)
class CaseCount:
    """How many cases a scenario expands to, and whether they had to be built to know it."""

    combinations: int   #: distinct allowed axis-value combinations, before repeats
    cases: int          #: ``combinations × repeats``
    built: bool         #: True when counting built every combination (covering arrays, sampling a huge product)

    def __str__(self) -> str:
        return f"{self.cases} cases"


def count_cases(spec: ScenarioSpec) -> CaseCount:
    """The number of cases :func:`expand` gives, with the same checks, building no :class:`Case`.

    A full expansion (and an n-wise one whose strength covers every axis) is
    counted in numpy, by components of the axes its constraints tie together
    (:data:`ENUMERATION_LIMIT` combinations per component at most), without
    listing the combinations; ``{random: N}`` over at most two million
    combinations counts the allowed ones the same way.  A covering array
    (pairwise, ``nwise``) and ``{random: N}`` over a larger product are built to
    be counted (``built=True``): their size is what the construction gives.

    Raises
    ------
    ExpansionError
        As :func:`combinations`: nothing left, more than ``spec.max_cases``, a
        random sample larger than the allowed combinations.
    """
    _refuse_searched(spec)
    sizes = [len(axis.values) for axis in spec.axes]
    product = math.prod(sizes)
    mode = spec.expand
    if mode.kind == "full" or (mode.kind == "nwise" and mode.strength >= len(sizes)):
        allowed = _check_full_count(spec, sizes, product)
        if allowed == 0:
            _expansion_error(spec, "the constraints exclude every case; nothing would run")
        return CaseCount(allowed, allowed * spec.repeats, built=False)
    if mode.kind == "random" and product <= 2_000_000 and mode.count * spec.repeats <= spec.max_cases:
        allowed = _full_count(spec, sizes, _rule_tables(spec, sizes)) if spec.constraints else product
        if mode.count > allowed:
            _expansion_error(spec, f"{{random: {mode.count}}} asks for more cases than the {allowed} "
                                   "allowed combinations; use expand: full")
        return CaseCount(mode.count, mode.count * spec.repeats, built=False)
    rows = combinations(spec)
    return CaseCount(len(rows), len(rows) * spec.repeats, built=True)


def combinations(spec: ScenarioSpec) -> list[tuple[int, ...]]:
    """Distinct axis-value index tuples (axes in file order) of the expansion, before repeats.

    Raises
    ------
    ExpansionError
        When nothing is left after the constraints, or the expansion exceeds ``spec.max_cases``.
    """
    _refuse_searched(spec)
    sizes = [len(axis.values) for axis in spec.axes]
    product = math.prod(sizes)
    position = {axis.name: index for index, axis in enumerate(spec.axes)}
    checks = _Constraints(spec.constraints, position, sizes)
    mode = spec.expand
    if mode.kind == "full" or (mode.kind == "nwise" and mode.strength >= len(sizes)):
        _check_full_count(spec, sizes, product)
        rows = _as_tuples(_full_rows(sizes, _rule_tables(spec, sizes)))
    elif mode.kind == "nwise":
        rows = covering_array(sizes, mode.strength, checks)
        rows = [row for row in rows if checks.allowed(row)]
    else:
        if mode.count * spec.repeats > spec.max_cases:
            _expansion_error(spec, f"{{random: {mode.count}}} × {spec.repeats} repeats = "
                                   f"{mode.count * spec.repeats} cases, more than max_cases={spec.max_cases}")
        rng = stream_rng(spec.seed, "expand.random")
        if product <= 2_000_000:
            allowed = _as_tuples(_full_rows(sizes, _rule_tables(spec, sizes)))
            if mode.count > len(allowed):
                _expansion_error(spec, f"{{random: {mode.count}}} asks for more cases than the {len(allowed)} "
                                       "allowed combinations; use expand: full")
            picked = rng.choice(len(allowed), size=mode.count, replace=False)
            rows = [allowed[index] for index in sorted(picked.tolist())]
        else:
            chosen: dict[tuple[int, ...], None] = {}
            attempts = 0
            while len(chosen) < mode.count:
                attempts += 1
                if attempts > 100 * mode.count + 10_000:
                    _expansion_error(spec, f"could not draw {mode.count} allowed combinations; the constraints "
                                           "exclude almost everything")
                row = tuple(int(rng.integers(size)) for size in sizes)
                if row not in chosen and checks.allowed(row):
                    chosen[row] = None
            rows = sorted(chosen)
    if not rows:
        _expansion_error(spec, "the constraints exclude every case; nothing would run")
    if len(rows) * spec.repeats > spec.max_cases:
        _expansion_error(spec, f"{len(rows)} combinations × {spec.repeats} repeats = {len(rows) * spec.repeats} "
                               f"cases, more than max_cases={spec.max_cases}")
    return rows


def expand(spec: ScenarioSpec) -> list[Case]:
    """All cases of a loaded :class:`~railcert.harness.scenario.ScenarioSpec`, in deterministic order."""
    rows = combinations(spec)
    # a million cases are a few million dicts and tuples, none in a reference cycle: the cyclic collector
    # would scan all of them again and again (about half the time) and free nothing
    collecting = gc.isenabled()
    gc.disable()
    try:
        return _build_cases(spec, rows)
    finally:
        if collecting:
            gc.enable()


def _build_cases(spec, rows: Sequence[tuple[int, ...]]) -> list[Case]:
    names = [axis.name for axis in spec.axes]
    requirements = tuple(spec.expect_requirements)
    # case_id_for's canonical JSON, assembled from each parameter's "name":value text (computed once per axis
    # value) in sorted name order: the same bytes json.dumps(sort_keys=True) writes, without a dump per case
    fragments = {name: json.dumps(name, ensure_ascii=True) + ":" + canonical_json(value)
                 for name, value in spec.parameters.items()}
    axis_fragments = [[json.dumps(axis.name, ensure_ascii=True) + ":" + canonical_json(value)
                       for value in axis.values] for axis in spec.axes]
    axis_of = {name: index for index, name in enumerate(names)}
    plan = [(axis_of[name], None) if name in axis_of else (None, fragments[name])
            for name in sorted(set(fragments) | set(names))]
    entries = []
    seen: dict[str, Mapping[str, Any]] = {}
    for row in rows:
        params = dict(spec.parameters)
        for axis, index in zip(spec.axes, row):
            params[axis.name] = axis.values[index]
        indices = dict(zip(names, row))
        body = '{"params":{' + ",".join([text if axis is None else axis_fragments[axis][row[axis]]
                                         for axis, text in plan]) + '},"repeat":'
        for repeat in range(spec.repeats):
            case_id = hashlib.sha256(f"{body}{repeat}}}".encode("ascii")).hexdigest()[:CASE_ID_LENGTH]
            if case_id in seen:
                _expansion_error(spec, f"case id collision {case_id} between {seen[case_id]} and {params}")
            seen[case_id] = params
            entries.append((case_id, params, repeat, indices))
    seeds = case_seeds(spec.seed, [entry[0] for entry in entries])
    return [Case(case_id=case_id, campaign=spec.campaign, scenario=spec.path, params=params, repeat=repeat,
                 seed=seed, requirements=requirements, axis_indices=indices)
            for (case_id, params, repeat, indices), seed in zip(entries, seeds)]


class CaseSelectionError(RailcertError):
    """``--case`` names no case, or a prefix that several cases share."""


def find_case(cases: Sequence[Case], selector: str) -> Case:
    """The case whose id is ``selector`` or starts with it (``first`` is the first case).

    Raises
    ------
    CaseSelectionError
        Naming the selector and, for an ambiguous prefix, the candidates.
    """
    if not cases:
        raise CaseSelectionError("the campaign has no cases")
    if selector == "first":
        return cases[0]
    matches = [case for case in cases if case.case_id.startswith(selector.lower())]
    if len(matches) == 1:
        return matches[0]
    campaign = cases[0].campaign
    if not matches:
        raise CaseSelectionError(f"--case={selector}: no case of campaign {campaign!r} has this id; "
                                 f"list them with 'railcert expand {cases[0].scenario}'")
    shown = ", ".join(case.case_id for case in matches[:5]) + (", ..." if len(matches) > 5 else "")
    raise CaseSelectionError(f"--case={selector}: {len(matches)} cases start with this prefix ({shown}); "
                             "give more digits")
