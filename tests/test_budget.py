import pytest

from halfcar.common.budget import BudgetError, array_bytes, memory_budget, parse_size, require


def test_parse_size_units():
    assert parse_size("512MB") == 512_000_000
    assert parse_size("2GiB") == 2 * 1024**3
    assert parse_size("1e6") == 1_000_000
    for bad in ("", "lots", "-1GB", "0", "3 parsecs"):
        with pytest.raises(BudgetError, match="HALFCAR_MEMORY_BUDGET"):
            parse_size(bad)


def test_require_refuses_over_budget_and_names_the_request(monkeypatch):
    monkeypatch.setenv("HALFCAR_MEMORY_BUDGET", "1MB")
    assert memory_budget() == 1_000_000
    require(array_bytes(100, 100), "small")  # 80 kB fits
    with pytest.raises(BudgetError, match=r"simulate: 1e7 s.*8 MB.*1 MB"):
        require(array_bytes(1000, 1000), "simulate: 1e7 s")
    with pytest.raises(BudgetError):
        require(float("nan"), "nan request")
