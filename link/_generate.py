"""Regenerate the committed dialect module from `link/nightshow.xml` (`make dialect`).

mavgen resolves `<include>common.xml</include>` next to the XML file, so the
dialect is copied into a temporary directory beside pymavlink's own
definitions of the included files; nothing of those is committed.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
XML = HERE / "nightshow.xml"
MODULE = HERE / "_dialect.py"


def generate(out: Path) -> None:
    """Run mavgen on the dialect, writing the Python module to `out`."""
    import pymavlink
    from pymavlink.generator import mavgen

    defs = Path(pymavlink.__file__).parent / "dialects" / "v20"
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("common.xml", "standard.xml", "minimal.xml"):
            shutil.copy(defs / name, Path(tmp) / name)
        xml = Path(tmp) / "nightshow.xml"
        shutil.copy(XML, xml)
        opts = mavgen.Opts(str(Path(tmp) / "out.py"), wire_protocol="2.0", language="Python3", validate=True,
                           strict_units=False)
        if not mavgen.mavgen(opts, [str(xml)]):
            raise SystemExit("mavgen failed")
        text = (Path(tmp) / "out.py").read_text()
    # The generator names its temporary input paths; keep the committed module path-free.
    text = text.replace(tmp, "link")
    out.write_text(text)


if __name__ == "__main__":
    generate(Path(sys.argv[1]) if len(sys.argv) > 1 else MODULE)
