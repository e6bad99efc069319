"""configs/drive.eds is the object dictionary of drivers/od.py, in CiA 306 form."""

from __future__ import annotations

import configparser

from drivers import eds
from drivers.od import build_dictionary


def test_shipped_eds_is_generated_from_the_dictionary() -> None:
    assert eds.main(["--check"]) == 0
    assert eds.DEFAULT_PATH.read_text(encoding="utf-8") == eds.render(
        build_dictionary(eds.RATED_TORQUE_MNM, eds.MAX_TORQUE_PERMILLE, eds.RESOLUTION))


def test_every_entry_is_described() -> None:
    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(eds.DEFAULT_PATH, encoding="utf-8")
    entries = build_dictionary(eds.RATED_TORQUE_MNM, eds.MAX_TORQUE_PERMILLE, eds.RESOLUTION)
    listed = {int(v, 16) for s in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects") for k, v in parser[s].items()
              if k != "SupportedObjects"}
    assert listed == {i for i, _ in entries}
    for (index, sub), e in entries.items():
        single = not any(i == index and s > 0 for i, s in entries)
        sec = parser[f"{index:04X}" if single else f"{index:04X}sub{sub:X}"]
        assert int(sec["DataType"], 16) == e.dtype
        assert sec["AccessType"] == {0: "ro", 1: "wo", 2: "rw", 3: "const"}[e.access]
        default = sec["DefaultValue"]
        if e.dtype.is_string:
            assert default.encode("latin-1") == e.text
        elif default.startswith("$NODEID+"):
            assert int(default.removeprefix("$NODEID+"), 16) == e.default
        else:
            assert int(default, 0) == e.default
        assert sec["PDOMapping"] == str(int(e.pdo_mappable))
        if not single:
            assert int(parser[f"{index:04X}"]["SubNumber"]) == sum(1 for i, _ in entries if i == index)
