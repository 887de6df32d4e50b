"""The same Monte Carlo sweep on a Dask cluster (a ``distributed.LocalCluster`` of two worker
processes) and locally: equal bit for bit, through the API (any executor) and through
``twmr montecarlo --dask ADDRESS`` (the same report file, byte for byte)."""

from __future__ import annotations

from pathlib import Path

import distributed
import pytest
from twmr import cli, montecarlo
from twmr.executors import InlineExecutor

SWEEP = [
    "--draws",
    "40",
    "--seed",
    "11",
    "--vary",
    "body_mass=30%",
    "--vary",
    "com_height=30%",
    "--vary",
    "initial_tilt=-0.3..0.3",
    "--set",
    "duration_s=2.0",
    "--controllers",
    "lqr,ismc,sta",
    "--no-progress",
]


def test_dask_equals_local_bit_for_bit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        kw = dict(
            draws=30,
            seed=5,
            vary=["body_mass=30%", "joint_coulomb=0..0.3", "slope=-0.05..0.05"],
            controllers=["lqr", "ismc"],
            overrides=["duration_s=2.0"],
            progress=False,
        )
        # S3 has Coulomb friction: those robots run alone, the S1 ones in SIMD lanes
        for name in ("s3", "s1"):
            local = montecarlo.run(name, executor=InlineExecutor(), **kw)  # type: ignore[arg-type]
            remote = montecarlo.run(
                name,
                executor=client.get_executor(),
                draws_per_task=4,
                **kw,  # type: ignore[arg-type]
            )
            assert local.values.tobytes() == remote.values.tobytes()
            for c in ("lqr", "ismc"):
                for key, col in local.columns[c].items():
                    assert col.tobytes() == remote.columns[c][key].tobytes(), (name, c, key)
        # as a user: the CLI with --dask writes the same report as the local run
        assert cli.main(["montecarlo", "s1", *SWEEP, "--out", str(tmp_path / "local")]) == 0
        assert (
            cli.main(
                [
                    "montecarlo",
                    "s1",
                    *SWEEP,
                    "--dask",
                    cluster.scheduler_address,
                    "--out",
                    str(tmp_path / "dask"),
                ]
            )
            == 0
        )
    a = (tmp_path / "local" / "report.json").read_bytes()
    b = (tmp_path / "dask" / "report.json").read_bytes()
    assert a == b
    assert b'"success_rate_pct"' in a
    capsys.readouterr()


def test_an_unreachable_scheduler_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(
        [
            "montecarlo",
            "s1",
            "--draws",
            "2",
            "--dask",
            "tcp://127.0.0.1:1",
            "--dask-timeout",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 2
    assert "no Dask scheduler answered at 'tcp://127.0.0.1:1'" in capsys.readouterr().err
