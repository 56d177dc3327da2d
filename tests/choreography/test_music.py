"""Music and cues in the show source: parsing, cue references, the .nshow carrying them."""

from __future__ import annotations

import wave

import pytest

from choreography.compile import compile_show
from choreography.errors import ShowSourceError
from choreography.showfile import decode_show, encode_show
from choreography.source import parse_show
from tests.conftest import SIMPLE_FORMATIONS


def _wav(path, seconds=1.0, rate=4000):
    with wave.open(str(path), "wb") as wf:
        wf.setnchannels(1)
        wf.setsampwidth(1)
        wf.setframerate(rate)
        wf.writeframes(bytes([128]) * int(rate * seconds))


MUSIC = """\
[music]
file = "song.wav"
offset = -1.5

[[cue]]
name = "intro"
at = 20.0

[[cue]]
name = "second"
at = 35.0

"""


def test_music_and_cues_travel_into_the_compiled_show(write_show, tmp_path):
    _wav(tmp_path / "song.wav")
    text = MUSIC + SIMPLE_FORMATIONS.replace("at = 20.0", 'at = "cue:intro"').replace("at = 35.0", 'at = "cue:second"')
    src = parse_show(write_show(text))
    assert src.formations[0].at_s == 20.0 and src.formations[1].at_s == 35.0
    show = compile_show(src)
    assert [c.name for c in show.cues] == ["intro", "second"]
    assert show.music.file_name == "song.wav" and show.music.offset_s == -1.5
    assert show.music.media_type == "audio/wav" and show.music.audio_time(0.0) == 1.5
    back = decode_show(encode_show(show))
    assert back.music.data == (tmp_path / "song.wav").read_bytes() and back.cues == show.cues


def test_tampered_music_is_refused(write_show, tmp_path):
    import io
    import zipfile

    _wav(tmp_path / "song.wav")
    show = compile_show(parse_show(write_show(MUSIC + SIMPLE_FORMATIONS)))
    data = encode_show(show)
    zin = zipfile.ZipFile(io.BytesIO(data))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zout:
        for info in zin.infolist():
            payload = zin.read(info)
            zout.writestr(info, payload + b"x" if info.filename == "music" else payload)
    from choreography.errors import ShowFileError
    with pytest.raises(ShowFileError, match="music does not match its SHA-256"):
        decode_show(buf.getvalue())


@pytest.mark.parametrize("snippet, match", [
    ('[music]\nfile = "nope.wav"\n', r"music\.file: cannot read"),
    ('[music]\nfile = "song.txt"\n', r"music\.file: expected an audio file"),
    ('[music]\nfile = "song.wav"\nvolume = 3\n', r"music\.volume: unknown key"),
    ('[[cue]]\nname = "a"\nat = 1\n[[cue]]\nname = "a"\nat = 2\n', r"cue\[2\]\.name: cue 'a' is already defined"),
    ('[[cue]]\nname = "a"\nat = -1\n', r"cue\[1\]\.at: expected a number >= 0"),
])
def test_bad_music_and_cues_name_the_key(write_show, tmp_path, snippet, match):
    _wav(tmp_path / "song.wav")
    (tmp_path / "song.txt").write_text("x")
    with pytest.raises(ShowSourceError, match=match):
        parse_show(write_show(snippet + SIMPLE_FORMATIONS))


def test_unknown_cue_lists_the_known_ones(write_show):
    text = '[[cue]]\nname = "drop"\nat = 20\n' + SIMPLE_FORMATIONS.replace("at = 20.0", 'at = "cue:dorp"')
    with pytest.raises(ShowSourceError, match=r"formation\[1\]\.at: no cue named 'dorp' \(cues: drop\)"):
        parse_show(write_show(text))
