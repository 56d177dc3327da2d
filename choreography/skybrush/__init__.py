"""Skybrush interchange: the `.skyc` compiled show and the `.skyb` per-drone binary, in and out.

Owns the readers and writers of both formats (`skyc`, `skyb`), the LED
light program bytecode (`bytecode`), Bézier conversions and the certified
cubic fit used on export (`bezier`), and the conversion between them and the
compiled show model (`convert`), with the `.skyb` return-home plan read off
the compiled contingency plan (`rth`). The formats are documented in
`docs/skybrush.md` with the libskybrush and skybrush.js sources they were
read from; no Skybrush code is used.
"""
