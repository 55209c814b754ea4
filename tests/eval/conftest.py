import numpy as np
import pytest

from tennislab.eval.record import ShotTable


def shot_table(**columns) -> ShotTable:
    """A shot table of len(first column) rows: the given columns, 'nothing known' elsewhere."""
    n = len(next(iter(columns.values())))
    table = ShotTable.empty(n)
    for name, value in columns.items():
        table.columns[name] = np.asarray(value, dtype=table.columns[name].dtype)
    return table


@pytest.fixture
def make_shots():
    return shot_table
