"""BVH (Biovision hierarchy) text reader and writer.

A BVH file has a HIERARCHY block (joints, their OFFSETs in the parent's frame, their CHANNELS in
file order, and End Sites) and a MOTION block (one line of channel values per frame). We keep
everything as stored: channel values raw (file units, degrees), channel order per joint as in the
file, End Site offsets kept, so that ``write_bvh(read_bvh(f))`` reproduces the file's numbers.

The hierarchy is parsed token by token (it is small); the MOTION block, which holds nearly all of
the bytes, is parsed in one vectorized call.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np

from .errors import BVHError

VALID_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


@dataclass
class Skeleton:
    """A BVH joint hierarchy.

    Parameters
    ----------
    names : list of str, length J
        Joint names in file order (parents always precede their children).
    parents : ndarray of shape (J,), int
        Index of each joint's parent, -1 for the root.
    offsets : ndarray of shape (J, 3)
        Each joint's OFFSET in its parent's frame (file units).
    channels : list of tuple of str, length J
        Each joint's channel names in file order (0, 3 or 6 of ``VALID_CHANNELS``).
    end_sites : dict of int -> ndarray of shape (3,)
        OFFSET of the End Site below joint ``i`` (at most one per joint, as in BVH).
    source : str
        The file the skeleton came from ('' if built in memory); used in error messages.
    """

    names: List[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: List[Tuple[str, ...]]
    end_sites: Dict[int, np.ndarray] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        self.names = list(self.names)
        self.parents = np.asarray(self.parents, dtype=int).reshape(-1)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self.channels = [tuple(c) for c in self.channels]
        self.end_sites = {int(k): np.asarray(v, dtype=np.float64).reshape(3)
                          for k, v in self.end_sites.items()}
        J = len(self.names)
        if not (len(self.parents) == len(self.offsets) == len(self.channels) == J):
            raise ValueError("names, parents, offsets and channels must have the same length")
        for j, p in enumerate(self.parents):
            if not (-1 <= p < j) or (p == -1) != (j == 0):
                raise ValueError(f"joint {self.names[j]!r}: parents must precede children, "
                                 "and only joint 0 is the root")

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return int(sum(len(c) for c in self.channels))

    @property
    def channel_starts(self) -> np.ndarray:
        """Column of each joint's first channel in a frame row, shape (J,)."""
        key = tuple(self.channels)  # cached: forward kinematics asks for it per joint
        cached = self.__dict__.get("_starts")
        if cached is None or cached[0] != key:
            counts = np.array([len(c) for c in key], dtype=int)
            cached = (key, np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int))
            self.__dict__["_starts"] = cached
        return cached[1]

    def index(self, name: str) -> int:
        """Index of joint ``name``; raises BVHError naming the file if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise BVHError(f"{self.source or '<skeleton>'}: no joint named {name!r}") from None

    def children(self, j: int) -> List[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def channel_column(self, joint: str, channel: str) -> int:
        """Column of ``channel`` (e.g. 'Zrotation') of ``joint`` in a frame row."""
        j = self.index(joint)
        try:
            return int(self.channel_starts[j] + self.channels[j].index(channel))
        except ValueError:
            raise BVHError(f"{self.source or '<skeleton>'}: joint {joint!r} has no channel "
                           f"{channel!r}") from None

    def rotation_columns(self, j: int) -> Tuple[np.ndarray, str]:
        """Columns of joint ``j``'s rotation channels and their axis order, e.g. 'ZYX'.

        Returns ``(cols, order)``: cols of shape (3,) (or (0,) and '' for a joint without
        rotation channels), order the axes in channel order.
        """
        start = self.channel_starts[j]
        cols, order = [], ""
        for k, c in enumerate(self.channels[j]):
            if c.endswith("rotation"):
                cols.append(start + k)
                order += c[0]
        return np.array(cols, dtype=int), order

    def position_columns(self, j: int) -> Tuple[np.ndarray, str]:
        """Columns of joint ``j``'s position channels and their axes, e.g. 'XYZ'."""
        start = self.channel_starts[j]
        cols, axes = [], ""
        for k, c in enumerate(self.channels[j]):
            if c.endswith("position"):
                cols.append(start + k)
                axes += c[0]
        return np.array(cols, dtype=int), axes

    def copy(self) -> "Skeleton":
        return Skeleton(list(self.names), self.parents.copy(), self.offsets.copy(),
                        list(self.channels), {k: v.copy() for k, v in self.end_sites.items()},
                        self.source)


@dataclass
class Motion:
    """A BVH motion: a skeleton and raw channel values.

    Parameters
    ----------
    skeleton : Skeleton
    frames : ndarray of shape (F, C)
        Channel values per frame, columns in the skeleton's channel order (file units, degrees).
    frame_time : float
        Seconds per frame as stated in the file.
    """

    skeleton: Skeleton
    frames: np.ndarray
    frame_time: float

    def __post_init__(self):
        self.frames = np.asarray(self.frames, dtype=np.float64)
        if self.frames.ndim != 2 or self.frames.shape[1] != self.skeleton.n_channels:
            raise ValueError(f"frames must have shape (F, {self.skeleton.n_channels}), "
                             f"got {self.frames.shape}")
        self.frame_time = float(self.frame_time)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def slice(self, a: int, b: int) -> "Motion":
        return Motion(self.skeleton, self.frames[a:b].copy(), self.frame_time)


# --------------------------------------------------------------------------------------------
# reading

_TOKEN = re.compile(r"\S+")


def _tokens(lines: Sequence[str]):
    """(token, 1-based line number) for the hierarchy lines."""
    for n, line in enumerate(lines, start=1):
        for m in _TOKEN.finditer(line):
            yield m.group(0), n


class _Parser:
    def __init__(self, path: str, lines: Sequence[str]):
        self.path = path
        self.toks = list(_tokens(lines))
        self.i = 0
        self.last_line = len(lines)

    def error(self, msg: str, line: int = None) -> BVHError:
        line = line if line is not None else (self.toks[self.i][1] if self.i < len(self.toks)
                                              else self.last_line)
        return BVHError(f"{self.path}:{line}: {msg}")

    def next(self, what: str) -> Tuple[str, int]:
        if self.i >= len(self.toks):
            raise self.error(f"unexpected end of HIERARCHY, expected {what}")
        t = self.toks[self.i]
        self.i += 1
        return t

    def expect(self, word: str):
        t, n = self.next(repr(word))
        if t != word:
            raise self.error(f"expected {word!r}, found {t!r}", n)

    def number(self, what: str) -> float:
        t, n = self.next(what)
        try:
            return float(t)
        except ValueError:
            raise self.error(f"expected a number for {what}, found {t!r}", n) from None

    def parse_joint(self, name: str, parent: int, out):
        names, parents, offsets, channels, end_sites = out
        self.expect("{")
        j = len(names)
        names.append(name)
        parents.append(parent)
        self.expect("OFFSET")
        offsets.append([self.number(f"OFFSET of {name}") for _ in range(3)])
        t, n = self.next("CHANNELS or JOINT")
        chans: Tuple[str, ...] = ()
        if t == "CHANNELS":
            cn, cl = self.next("channel count")
            try:
                count = int(cn)
            except ValueError:
                raise self.error(f"bad channel count {cn!r} for {name}", cl) from None
            if count not in (0, 3, 6):
                raise self.error(f"joint {name}: {count} channels (expected 0, 3 or 6)", cl)
            cs = []
            for _ in range(count):
                c, ln = self.next("channel name")
                if c not in VALID_CHANNELS:
                    raise self.error(f"joint {name}: unknown channel {c!r}", ln)
                cs.append(c)
            if len(set(cs)) != len(cs):
                raise self.error(f"joint {name}: repeated channel", cl)
            if sum(c.endswith("rotation") for c in cs) not in (0, 3):
                raise self.error(f"joint {name}: needs all three rotation channels", cl)
            chans = tuple(cs)
            t, n = self.next("JOINT, End Site or }")
        channels.append(chans)
        while t != "}":
            if t == "JOINT":
                child, _ = self.next("joint name")
                self.parse_joint(child, j, out)
            elif t == "End":
                self.expect("Site")
                self.expect("{")
                self.expect("OFFSET")
                if j in end_sites:
                    raise self.error(f"joint {name}: more than one End Site", n)
                end_sites[j] = [self.number(f"End Site OFFSET of {name}") for _ in range(3)]
                self.expect("}")
            else:
                raise self.error(f"expected JOINT, End Site or '}}' in {name}, found {t!r}", n)
            t, n = self.next("JOINT, End Site or }")

    def parse(self) -> Skeleton:
        self.expect("HIERARCHY")
        self.expect("ROOT")
        root, _ = self.next("root name")
        out = ([], [], [], [], {})
        self.parse_joint(root, -1, out)
        if self.i != len(self.toks):
            t, n = self.toks[self.i]
            raise self.error(f"unexpected {t!r} after the root joint (one ROOT supported)", n)
        names, parents, offsets, channels, end_sites = out
        if len(set(names)) != len(names):
            dup = sorted({x for x in names if names.count(x) > 1})
            raise BVHError(f"{self.path}: duplicate joint names {dup}")
        return Skeleton(names, parents, offsets, channels, end_sites, source=self.path)


def _header_value(line: str, key: str, path: str, lineno: int) -> str:
    if not line.strip().startswith(key):
        raise BVHError(f"{path}:{lineno}: expected {key!r}, found {line.strip()[:40]!r}")
    return line.strip()[len(key):].strip()


def _parse_motion_values(body: str, n_frames: int, n_channels: int, path: str,
                         first_line: int) -> np.ndarray:
    """The MOTION block's numbers as (F, C); vectorized, with a per-line fallback for errors."""
    try:
        values = np.array(body.split(), dtype=np.float64)
        ok = values.size == n_frames * n_channels
    except ValueError:
        ok = False
    if ok:
        return values.reshape(n_frames, n_channels)
    # Slow path only to name the culprit line.
    lines = body.split("\n")
    rows = 0
    for k, line in enumerate(lines):
        parts = line.split()
        if not parts:
            continue
        lineno = first_line + k
        if len(parts) != n_channels:
            raise BVHError(f"{path}:{lineno}: frame has {len(parts)} values, expected "
                           f"{n_channels}")
        for p in parts:
            try:
                float(p)
            except ValueError:
                raise BVHError(f"{path}:{lineno}: not a number: {p!r}") from None
        rows += 1
    raise BVHError(f"{path}:{first_line + len(lines) - 1}: {rows} frames, header says "
                   f"{n_frames}")


def parse_bvh(text: str, path: str = "<string>") -> Motion:
    """Parse BVH text. See :func:`read_bvh`."""
    m = re.search(r"^\s*MOTION\s*$", text, flags=re.MULTILINE)
    if m is None:
        raise BVHError(f"{path}: no MOTION section")
    head = text[:m.start()]
    head_lines = head.split("\n")
    try:
        skeleton = _Parser(path, head_lines).parse()
    except RecursionError:
        raise BVHError(f"{path}: the HIERARCHY nests joints too deeply") from None
    rest = text[m.end():]
    # Line numbers: the MOTION line is len(head_lines); the next lines follow.
    motion_line = len(head_lines)
    rest_lines = rest.split("\n", 3)
    # rest_lines[0] is the remainder of the MOTION line (empty).
    if len(rest_lines) < 3:
        raise BVHError(f"{path}:{motion_line}: MOTION section lacks Frames/Frame Time")
    fl, tl = motion_line + 1, motion_line + 2
    fr = _header_value(rest_lines[1], "Frames:", path, fl)
    ft = _header_value(rest_lines[2], "Frame Time:", path, tl)
    try:
        n_frames = int(fr)
    except ValueError:
        raise BVHError(f"{path}:{fl}: bad frame count {fr!r}") from None
    try:
        frame_time = float(ft)
    except ValueError:
        raise BVHError(f"{path}:{tl}: bad frame time {ft!r}") from None
    if n_frames < 0 or not frame_time > 0:
        raise BVHError(f"{path}:{fl}: frame count must be >= 0 and frame time > 0")
    body = rest_lines[3] if len(rest_lines) > 3 else ""
    frames = _parse_motion_values(body, n_frames, skeleton.n_channels, path, tl + 1)
    if not np.all(np.isfinite(frames)):
        bad = int(np.argwhere(~np.isfinite(frames))[0, 0])
        raise BVHError(f"{path}: frame {bad + 1} holds a non-finite value")
    return Motion(skeleton, frames, frame_time)


def read_bvh(path) -> Motion:
    """Read a BVH file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Motion
        Raw channel values (F, C) in file order, the skeleton with its End Sites.

    Raises
    ------
    BVHError
        The file is missing or malformed; the message names the file and the line.
    """
    path = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise BVHError(f"{path}: cannot read ({e.strerror or e})") from None
    return parse_bvh(text, path)


# --------------------------------------------------------------------------------------------
# writing

def _fmt(v: float, digits: int) -> str:
    s = f"{v:.{digits}f}"
    return "0" if s.strip("-0.") == "" else s


def format_bvh(motion: Motion, digits: int = 6) -> str:
    """BVH text of a motion (tabs for indentation, ``digits`` decimals)."""
    sk = motion.skeleton
    out = ["HIERARCHY"]

    def off(v):
        return " ".join(_fmt(x, digits) for x in v)

    def emit(j: int, depth: int):
        ind = "\t" * depth
        kind = "ROOT" if sk.parents[j] < 0 else "JOINT"
        out.append(f"{ind}{kind} {sk.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {off(sk.offsets[j])}")
        if sk.channels[j]:
            out.append(f"{ind}\tCHANNELS {len(sk.channels[j])} {' '.join(sk.channels[j])}")
        for c in sk.children(j):
            emit(c, depth + 1)
        if j in sk.end_sites:
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {off(sk.end_sites[j])}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    emit(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {motion.n_frames}")
    out.append(f"Frame Time: {motion.frame_time:.8g}")
    text = "\n".join(out) + "\n"
    if motion.n_frames:
        rows = np.char.mod(f"%.{digits}f", motion.frames)
        text += "\n".join(" ".join(r) for r in rows) + "\n"
    return text


def write_bvh(path, motion: Motion, digits: int = 6) -> None:
    """Write a motion as a BVH file (``digits`` decimals for offsets and channel values).

    Joints are written in the skeleton's order, which must be a depth-first order (as read).
    """
    sk = motion.skeleton
    order = []

    def dfs(j):
        order.append(j)
        for c in sk.children(j):
            dfs(c)

    dfs(0)
    if order != list(range(sk.n_joints)):
        raise BVHError(f"{path}: the skeleton's joints are not in depth-first order")
    Path(path).write_text(format_bvh(motion, digits), encoding="utf-8")
