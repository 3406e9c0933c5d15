"""The exporters' shared ground: no name from the data writes outside the folder."""

from __future__ import annotations

import pytest
from support.reliability import record

from exporters.source import inside
from wildlift.errors import ExportError


def test_names_from_the_data_never_leave_the_export_folder(tmp_path):
    assert inside(tmp_path, "images/v1/000001.jpg") == (tmp_path / "images/v1/000001.jpg"
                                                        ).resolve()
    for escape in ("../x.txt", "images/../../x", "/etc/passwd", "seqinfo/../../../x.ini", "."):
        with pytest.raises(ExportError, match="outside the export folder"):
            inside(tmp_path, escape)
    assert list(tmp_path.iterdir()) == []
    record("security", "export paths that would leave the export folder", refused=5)
