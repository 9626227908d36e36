import numpy as np
import pytest

from riskcvar.config import to_dataclass, to_dict
from riskcvar.grid import GridSpec


def test_cell_convention_rows_are_y_cols_are_x():
    g = GridSpec(size=4, resolution=0.5)  # covers [-1, 1) in x and y
    row, col, inside = g.cell_of(np.array([[0.9, -0.9], [-1.0, 0.1], [1.0, 0.0]]))
    assert row.tolist()[:2] == [0, 2] and col.tolist()[:2] == [3, 0]
    assert inside.tolist() == [True, True, False]
    x, y = g.centres()
    assert x[0, 3] == pytest.approx(0.75) and y[0, 3] == pytest.approx(-0.75)
    assert g.extent == 2.0 and g.origin == (-1.0, -1.0) and g.shape == (4, 4)


def test_bad_grid_and_config_round_trip():
    with pytest.raises(ValueError):
        GridSpec(size=0)
    g = to_dataclass(GridSpec, {"size": 32})
    assert g == GridSpec(32, 0.25) and to_dict(g) == {"size": 32, "resolution": 0.25}
    with pytest.raises(Exception, match="nope"):
        to_dataclass(GridSpec, {"nope": 1})
