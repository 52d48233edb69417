"""Bad input to every subcommand: exit code 2, one line on stderr starting `jaxsus: error: `,
no traceback, nothing written (tests/cli_check.py). Each case runs in its own folder (the
working directory too, so a default output folder would land there) and is refused before
any simulation: the whole table takes seconds.

The other files keep their own, subcommand-specific tables (test_cli.py, test_montecarlo.py,
test_sweep.py, test_frf.py, test_identify.py, test_tuning.py); `tune --resume` with changed
settings, which needs a real checkpoint, is in test_tuning.py.
"""

import io
import json

import numpy as np
import pytest

import jaxsus
from cli_check import assert_usage_error


def _inputs(root):
    """The files the cases name, in `root`: {placeholder: path}."""
    (root / "bad.json").write_text("{not json")
    (root / "list.json").write_text("[1, 2]")
    (root / "vic_extra.json").write_text(json.dumps({**jaxsus.VIC().to_dict(), "bogus": 1}))
    (root / "blocker").write_text("a file where a folder is wanted")
    np.save(root / "road.npy", np.zeros((1, 300)))
    (root / "bad.csv").write_text("a,b\n1,zz\n")
    (root / "empty.csv").write_text("")
    (root / "nan.csv").write_text("0.0,nan,0.1\n")
    buf = io.BytesIO()
    np.savez(buf, fingerprint=np.asarray("x"), done=np.asarray(1), u=np.zeros(200))
    (root / "torn.npz").write_bytes(buf.getvalue()[: len(buf.getvalue()) // 2])  # cut short
    (root / "junk.npz").write_bytes(b"\x00not a zip file\xff" * 10)
    tune_dir = root / "tune_torn"
    tune_dir.mkdir()
    (tune_dir / "checkpoint.npz").write_bytes((root / "torn.npz").read_bytes())
    return {"bad": root / "bad.json", "list": root / "list.json", "missing": root / "none.json",
            "vicx": root / "vic_extra.json", "blocked": root / "blocker" / "sub",
            "road": root / "road.npy", "badcsv": root / "bad.csv", "empty": root / "empty.csv",
            "nancsv": root / "nan.csv", "torn": root / "torn.npz", "junk": root / "junk.npz",
            "tune_torn": tune_dir, "out": root / "out"}


CASES = [
    # paper
    ("paper --quick --full", "not allowed with argument --quick"),
    ("paper --quick --out {blocked}", "cannot write to --out"),
    ("paper --quick --bogus", "unrecognized arguments: --bogus"),
    # compare
    ("compare --n-roads 0 --out-dir {out}", "--n-roads must be >= 1"),
    ("compare --duration -1 --out-dir {out}", "--duration must be > 0"),
    ("compare --dt 0 --out-dir {out}", "--dt must be > 0"),
    ("compare --soil mud --out-dir {out}", "unknown soil 'mud'"),
    ("compare --soil {bad} --out-dir {out}", "is not valid JSON"),
    ("compare --force-limit 0 --out-dir {out}", "--force-limit must be > 0"),
    ("compare --n-roads 1 --duration 0.1 --out-dir {blocked}", "cannot write to --out-dir"),
    # lqr
    ("lqr --weights 0.8 0 0", "no stabilising solution"),
    ("lqr --weights 1 2", "expected 3 arguments"),
    ("lqr --weights a b c", "invalid float value: 'a'"),
    ("lqr --weights nan 1 1", "must be finite"),
    ("lqr --weights -1 1 1", "q1 must be > 0"),
    # frf
    ("frf --terrain mud --out {out}", "invalid choice: 'mud'"),
    ("frf --n-roads 0 --out {out}", "--n-roads must be >= 1"),
    ("frf --controller vic --vic-params {missing} --out {out}", "VIC parameter file not found"),
    ("frf --controller vic --vic-params {bad} --out {out}", "is not valid JSON"),
    ("frf --controller vic --vic-params {list} --out {out}", "must hold a JSON object"),
    ("frf --controller vic --vic-params {vicx} --out {out}", "unknown key(s) bogus"),
    ("frf --vic-params {vicx} --out {out}", "only applies to --controller vic"),
    ("frf --out {blocked}", "cannot write to --out"),
    ("frf --unloading-stiffness 4e7 --out {out}", "only applies to --terrain rut"),
    ("frf --terrain rut --unloading-stiffness 0 --out {out}", "--unloading-stiffness must be > 0"),
    ("frf --terrain rut --speed 0 --out {out}", "--speed must be > 0"),
    ("frf --terrain rut --amplitude 1e-3 --out {out}",
     "--amplitude only applies to --terrain rut --vehicle half"),
    ("frf --terrain rut --vehicle half --dwell-n 0 --out {out}", "--dwell-n must be"),
    ("frf --terrain rut --vehicle half --dwell-band 5 2 --out {out}", "the dwell band must"),
    ("frf --terrain rut --unloading-slope 1e9 --out {out}", "needs A_u = 0"),
    # tune
    ("tune --init {missing} --steps 1 --out {out}", "VIC parameter file not found"),
    ("tune --init {bad} --steps 1 --out {out}", "is not valid JSON"),
    ("tune --init {list} --steps 1 --out {out}", "must hold a JSON object"),
    ("tune --init {vicx} --steps 1 --out {out}", "unknown key(s) bogus"),
    ("tune --popsize 1 --out {out}", "--popsize must be >= 2"),
    ("tune --method cma-es --popsize 1 --out {out}", "--popsize must be >= 2"),
    ("tune --lr 0 --out {out}", "--lr must be > 0"),
    ("tune --lr -0.1 --out {out}", "--lr must be > 0"),
    ("tune --lr nan --out {out}", "--lr must be > 0"),
    ("tune --method newton --out {out}", "invalid choice: 'newton'"),
    ("tune --steps 0 --out {out}", "--steps must be >= 1"),
    ("tune --n-roads 0 --out {out}", "--n-roads must be >= 1"),
    ("tune --heldout-every -1 --out {out}", "--heldout-every must be >= 0"),
    ("tune --duration 0.0005 --out {out}", "n_steps must be an integer >= 2"),
    ("tune --soil mud --out {out}", "unknown soil 'mud'"),
    ("tune --method random --resume --out {out}", "not checkpointed"),
    ("tune --steps 1 --n-roads 1 --duration 0.05 --out {blocked}", "cannot create the folder"),
    ("tune --resume --steps 1 --out {tune_torn}", "could not be read"),
    ("tune --steps 1 --out {tune_torn}", "pass --resume"),
    ("tune --controller mlp --mlp-width 0 --out {out}", "--mlp-width must be >= 1"),
    ("tune --controller mlp --mlp-depth 0 --out {out}", "--mlp-depth must be >= 1"),
    ("tune --controller mlp --mlp-decimation 0 --out {out}", "--mlp-decimation must be >= 1"),
    ("tune --controller mlp --mlp-decimation 7 --out {out}",
     "--mlp-decimation must divide the 200 previewed periods (1 to 200), got 7"),
    ("tune --controller mlp --mlp-force-scale 0 --out {out}", "--mlp-force-scale must be > 0"),
    ("tune --controller mlp --init {vicx} --out {out}", "expected an MLP parameter file"),
    ("tune --controller skyhook --init {vicx} --out {out}", "the one key c_sky"),
    ("tune --controller skyhook --init lqr --out {out}", "for skyhook give a file"),
    ("tune --controller skyhook --fixed-impedance --out {out}", "--controller vic or modal only"),
    ("tune --controller modal --out {out}", "needs --vehicle half"),
    ("tune --vehicle half --controller modal --init lqr --out {out}",
     "for the modal VIC give a VIC or modal VIC file"),
    ("tune --vehicle half --controller modal --init {list} --out {out}", "must hold a JSON object"),
    ("tune --constraints exact --out {out}", "invalid choice: 'exact'"),
    ("tune --constraint-margin -1 --out {out}", "--constraint-margin must be >= 0"),
    # montecarlo
    ("montecarlo --classes Z --out {out}", "--classes: each must be one of A-H"),
    ("montecarlo --n-roads 0 --out {out}", "--n-roads must be >= 1"),
    ("montecarlo --duration 0.001 --out {out}", "under two periods"),
    ("montecarlo --checkpoint {out}/run.txt --out {out}", "--checkpoint must be a .npz file"),
    ("montecarlo --vic-params {bad} --out {out}", "is not valid JSON"),
    ("montecarlo --classes C --speeds 20 --terrain rigid --controllers passive --n-roads 1 "
     "--duration 0.05 --out {blocked}", "cannot write to --out"),
    ("montecarlo --classes C --speeds 20 --terrain rigid --controllers passive --n-roads 1 "
     "--duration 0.05 --checkpoint {torn}", "could not be read"),
    ("montecarlo --classes C --speeds 20 --terrain rigid --controllers passive --n-roads 1 "
     "--duration 0.05 --checkpoint {junk}", "could not be read"),
    # sweep
    ("sweep --param nope --values 1 --out {out}", "unknown sweep parameter 'nope'"),
    ("sweep --param K_base --range 5 1 --out {out}", "LO < HI"),
    ("sweep --param K_base --values nan --out {out}", "--values must be"),
    ("sweep --param K_base --out {out}", "one of the arguments --values --range is required"),
    ("sweep --param K_base --values 1000 --road {missing} --out {out}", "road file not found"),
    ("sweep --param K_base --values 1000 --road {badcsv} --out {out}", "could not be read"),
    ("sweep --param K_base --values 1000 --n-roads 1 --duration 0.05 --out {blocked}",
     "cannot write to --out"),
    # simulate
    ("simulate --road {missing}", "road file not found"),
    ("simulate --road {empty}", "need at least 1 road of >= 2 samples"),
    ("simulate --road {nancsv}", "non-finite value"),
    ("simulate --road {road} --out {out}/m.txt", "--out must end in .csv or .json"),
    ("simulate --road {road} --out {blocked}/m.csv", "cannot write to --out"),
    ("simulate --road {road} --metrics bogus", "--metrics must be all, core or"),
    ("simulate --road {road} --soil {bad}", "is not valid JSON"),
    ("simulate --road {road} --substeps 0", "--substeps must be >= 1"),
    ("simulate --road {road} --checkpoint {torn}", "could not be read"),
    ("simulate --road {road} --terrain rut --unloading-stiffness 0",
     "--unloading-stiffness must be > 0"),
    ("simulate --road {road} --terrain rut --unloading-stiffness=-4e8",
     "--unloading-stiffness must be > 0"),
    ("simulate --road {road} --terrain rut --unloading-slope=-1", "--unloading-slope must be >= 0"),
    ("simulate --road {road} --terrain rut --cell-size 0", "--cell-size must be > 0"),
    ("simulate --road {road} --terrain rut --n-sub 0", "--n-sub must be >= 1"),
    ("simulate --road {road} --terrain rut --speed 0", "--speed must be > 0"),
    ("simulate --road {road} --terrain rut --speed=-20", "--speed must be > 0"),
    ("simulate --road {road} --unloading-stiffness 4e7",
     "--unloading-stiffness only applies to --terrain rut"),
    ("simulate --road {road} --terrain rut --substeps 2", "substeps must be 1 on a RutTerrain"),
    ("simulate --road {road} --terrain rut --contact unit_delay",
     "'unit_delay' is not available on a RutTerrain"),
    ("simulate --road {road} --terrain mud", "argument --terrain: invalid choice"),
    ("simulate --road {road} --controller mlp", "--controller mlp needs its parameters"),
    ("simulate --road {road} --mlp-params {vicx}", "--mlp-params only applies to --controller"),
    ("simulate --road {road} --controller mlp --mlp-params {missing}",
     "MLP parameter file not found"),
    ("simulate --road {road} --controller mlp --mlp-params {bad}", "is not valid JSON"),
    ("simulate --road {road} --controller mlp --mlp-params {vicx}",
     "expected an MLP parameter file"),
    # road
    ("road --class Q --out {out}/r.npy", "road class must be one of A-H"),
    ("road --out {out}/r.dat", "--out must end in .npy or .csv or .txt"),
    ("road --f-min 0 --out {out}/r.npy", "--f-min must be > 0"),
    ("road --n-roads 0 --out {out}/r.npy", "--n-roads must be >= 1"),
    ("road --duration 0.0005 --out {out}/r.npy", "n_steps must be >= 2"),
    ("road --out {blocked}/r.npy", "cannot create the folder"),
    # identify
    ("identify {missing}", "plate-test file not found"),
    ("identify {badcsv}", "lacks column(s)"),
    ("identify {empty}", "is empty"),
    ("identify {road}", "is not a text CSV file"),
    ("identify", "the following arguments are required"),
    # soil-test
    ("soil-test --soil mud --out {out}/p.csv", "unknown soil 'mud'"),
    ("soil-test --soil {bad} --out {out}/p.csv", "is not valid JSON"),
    ("soil-test --radii 0.05 --out {out}/p.csv", "at least 2 distinct plate radii"),
    ("soil-test --noise bogus --out {out}/p.csv", "--noise: cannot read 'bogus'"),
    ("soil-test --points 0 --out {out}/p.csv", "n_points must be an integer"),
    ("soil-test --z-max -1 --out {out}/p.csv", "z_max must be in (0, inf) m"),
    ("soil-test --out {blocked}/p.csv", "cannot create the folder"),
    # multipass
    ("multipass --passes 0 --out {out}", "--passes must be >= 1"),
    ("multipass --passes 1.5 --out {out}", "--passes must be an integer"),
    ("multipass --load 0 --out {out}", "--load must be > 0"),
    ("multipass --load -4000 --out {out}", "--load must be > 0"),
    ("multipass --unloading-stiffness 0 --out {out}", "--unloading-stiffness must be > 0"),
    ("multipass --unloading-stiffness nan --out {out}", "--unloading-stiffness must be > 0"),
    ("multipass --unloading-slope -1 --out {out}", "--unloading-slope must be >= 0"),
    ("multipass --cell-size 0 --out {out}", "--cell-size must be > 0"),
    ("multipass --cell-size -0.005 --out {out}", "--cell-size must be > 0"),
    ("multipass --soil mud --out {out}", "unknown soil 'mud'"),
    ("multipass --soil {bad} --out {out}", "is not valid JSON"),
    ("multipass --passes 1 --out {blocked}", "cannot write to --out"),
]


def test_the_table_covers_every_subcommand():
    from jaxsus.cli._main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    tested = {argv.split()[0] for argv, _ in CASES}
    assert tested == set(sub.choices) - {"soils"}  # `soils` takes no input to get wrong


@pytest.mark.parametrize("argv,match", CASES, ids=[a for a, _ in CASES])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(capsys, tmp_path, monkeypatch, argv,
                                                         match):
    files = _inputs(tmp_path)
    monkeypatch.chdir(tmp_path)  # a default output folder would be created here
    assert_usage_error(capsys, [a.format(**files) for a in argv.split()], tmp_path, match)
