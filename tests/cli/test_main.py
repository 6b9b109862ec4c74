"""The roadload console script: numerical commands, errors as one line and exit code 2."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from roadload_cli.main import main

SIZES = [
    "--simulations-per-situation",
    "2",
    "--profile-length-km",
    "0.4",
    "--virtual-customers",
    "60",
    "--bootstrap-replicates",
    "20",
]
SMALL = [*SIZES, "--workers", "1", "--quiet"]


def run_ok(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


def run_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        code = main(argv)
        raise SystemExit(code)
    out, err = capsys.readouterr()
    assert exc.value.code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("results")
    paths = {
        "A": d / "a.json",
        "B": d / "b.json",
        "A_kt": d / "a_kt.json",
        "A_short": d / "a_short.json",
    }
    assert main(["campaign", "run", "--region", "A", *SMALL, "--out", str(paths["A"])]) == 0
    assert main(["campaign", "run", "--region", "B", *SMALL, "--out", str(paths["B"])]) == 0
    assert (
        main(
            [
                "campaign",
                "run",
                "--region",
                "A",
                *SMALL,
                "--tyre-stiffness-factor",
                "1.25",
                "--out",
                str(paths["A_kt"]),
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "campaign",
                "run",
                "--region",
                "A",
                *SMALL,
                "--mileage-km",
                "1000",
                "--out",
                str(paths["A_short"]),
            ]
        )
        == 0
    )
    return paths


def test_result_json_has_every_documented_field(results: dict[str, Path]) -> None:
    doc = json.loads(results["A"].read_text())
    for key in (
        "schema_version",
        "region",
        "seed",
        "settings",
        "vehicle",
        "vehicle_overrides",
        "provenance",
        "situations",
        "simulations",
        "draws",
        "customers",
        "customer_simulation",
        "quantiles",
        "design_quantile_interval",
    ):
        assert key in doc, key
    assert doc["region"] == "A" and doc["seed"] == 1
    assert doc["settings"]["simulations_per_situation"] == 2
    assert doc["settings"]["virtual_customers"] == 60
    assert doc["settings"]["usage_model"] == "dirichlet"
    assert len(doc["situations"]) == 15 and doc["situations"][0] == {
        "road_type": "city",
        "payload": "0%",
    }
    for c in ("sprung_acceleration", "unsprung_acceleration"):
        assert np.asarray(doc["simulations"][c]).shape == (2, 15)
        assert np.asarray(doc["customers"][c]).shape == (60,)
        assert set(doc["quantiles"][c]) == {"0.01", "0.1", "0.5", "0.9", "0.99"}
        iv = doc["design_quantile_interval"][c]
        assert iv["low"] <= iv["estimate"] <= iv["high"] and iv["confidence_level"] == 0.95
    for k in ("S0", "theta", "speed_kmh"):
        assert np.asarray(doc["draws"][k]).shape == (2, 15)
    assert doc["provenance"]["version"]
    kt = json.loads(results["A_kt"].read_text())
    # The flag is the campaign setting now (declared once), no longer a vehicle override.
    assert kt["vehicle_overrides"] == {} and kt["settings"]["tyre_stiffness_factor"] == 1.25
    assert kt["vehicle"]["tyre_stiffness_n_per_m"] == pytest.approx(250000.0)
    assert kt["draws"] == doc["draws"], "a variant reuses the seed: same roads and speeds"


def test_compare_prints_a_life_table(results: dict[str, Path], capsys) -> None:
    out = run_ok(
        [
            "campaign",
            "compare",
            str(results["A"]),
            str(results["B"]),
            str(results["A_kt"]),
            "--reference",
            str(results["A"]),
        ],
        capsys,
    )
    assert "q=0.99" in out and str(results["B"]) in out
    lines = [ln for ln in out.splitlines() if ln.startswith(str(results["A"]))]
    # the reference's life at the design quantile is the target mileage by definition
    assert "200000" in lines[0].replace("2e+05", "200000")


def test_compare_refuses_mismatched_mileage(results: dict[str, Path], capsys) -> None:
    line = run_error(
        ["campaign", "compare", str(results["A_short"]), "--reference", str(results["A"])], capsys
    )
    assert "mileage_km differs" in line


def test_compare_refuses_a_file_that_is_not_a_result(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "x.json"
    bad.write_text('{"a": 1}')
    assert "not a roadload campaign result" in run_error(
        ["campaign", "compare", str(bad), "--reference", str(bad)], capsys
    )
    bad.write_text("{nope")
    assert "not JSON" in run_error(
        ["campaign", "compare", str(bad), "--reference", str(bad)], capsys
    )


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--simulations-per-situation", "0"], "must be >= 1"),
        (["--speed-correlation", "2"], "speed_correlation"),
        (["--criteria", "sprung_acceleration,bogus"], "criteria"),
        (["--band-per-m", "0.01", "40"], "Nyquist"),
        (["--mileage-km", "abc"], "not a number"),
    ],
)
def test_bad_settings_are_one_line_errors(extra, needle, tmp_path: Path, capsys) -> None:
    line = run_error(
        ["campaign", "run", "--region", "A", *extra, "--out", str(tmp_path / "r.json")], capsys
    )
    assert needle in line
    assert not (tmp_path / "r.json").exists()


def test_bad_region_vehicle_and_output(tmp_path: Path, capsys) -> None:
    out = str(tmp_path / "r.json")
    assert "unknown region 'C'" in run_error(
        ["campaign", "run", "--region", "C", "--out", out], capsys
    )
    assert "no such file" in run_error(
        [
            "campaign",
            "run",
            "--region",
            "A",
            "--vehicle",
            str(tmp_path / "none.json"),
            "--out",
            out,
        ],
        capsys,
    )
    v = tmp_path / "v.json"
    v.write_text(json.dumps({"tyre_stiffness_n_per_m": -5}))
    assert "tyre_stiffness_n_per_m" in run_error(
        ["campaign", "run", "--region", "A", "--vehicle", str(v), "--out", out], capsys
    )
    assert "does not exist" in run_error(
        ["campaign", "run", "--region", "A", "--out", str(tmp_path / "no" / "r.json")], capsys
    )
    assert "required" in run_error(["campaign", "run", "--region", "A"], capsys)


def test_dataset_with_s0_outside_the_iso_bounds_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from roadload import reference_document

    doc = reference_document()
    # Table 2's 114.38·10⁻⁶ m³, typed without its 10⁻⁶.
    doc["regions"]["A"]["road_types"]["city"]["S0_mean"] = 114.38
    whole = tmp_path / "regions.json"
    whole.write_text(json.dumps(doc))
    one = tmp_path / "A.json"
    one.write_text(json.dumps(doc["regions"]["A"]))
    out = tmp_path / "r.json"
    for dataset in (["--dataset", str(whole), "--region", "A"], ["--dataset", str(one)]):
        line = run_error(["campaign", "run", *dataset, *SMALL, "--out", str(out)], capsys)
        assert line.startswith("roadload: error: region A, road_types.city: S0_mean 114.38 m³ ")
        assert "ISO 8608 bounds 1e-08 to 0.524288 m³ (0.01 to 524288·10⁻⁶ m³" in line
    assert not out.exists()


def test_vehicle_file_is_used(tmp_path: Path, capsys) -> None:
    v = tmp_path / "v.json"
    v.write_text(
        json.dumps({"sprung_mass_kg": {"0%": 300, "50%": 350, "100%": 400}, "unsprung_mass_kg": 45})
    )
    out = tmp_path / "r.json"
    run_ok(
        ["campaign", "run", "--region", "B", *SMALL, "--vehicle", str(v), "--out", str(out)], capsys
    )
    doc = json.loads(out.read_text())
    assert (
        doc["vehicle"]["sprung_mass_kg"]["50%"] == 350 and doc["vehicle"]["unsprung_mass_kg"] == 45
    )


def test_road_generate_and_identify(tmp_path: Path, capsys) -> None:
    csv = tmp_path / "p.csv"
    run_ok(
        [
            "road",
            "generate",
            "--s0",
            "1e-4",
            "--theta",
            "1.2",
            "--length-km",
            "2",
            "--seed",
            "3",
            "--out",
            str(csv),
        ],
        capsys,
    )
    lines = csv.read_text().splitlines()
    assert lines[0] == "distance_m,height_m" and len(lines) == 1 + 40000
    crg = tmp_path / "p.crg"
    run_ok(
        [
            "road",
            "generate",
            "--s0",
            "1e-4",
            "--stationary",
            "--length-km",
            "0.5",
            "--out",
            str(crg),
        ],
        capsys,
    )
    assert crg.read_text().startswith("$CT")
    out = run_ok(["road", "identify", str(csv)], capsys)
    assert "S0" in out and "IRI" in out and "class" in out
    assert "must end in .csv or .crg" in run_error(
        ["road", "generate", "--s0", "1e-4", "--length-km", "1", "--out", str(tmp_path / "p.txt")],
        capsys,
    )
    assert "positive" in run_error(
        ["road", "generate", "--s0", "-1", "--length-km", "1", "--out", str(csv)], capsys
    )


@pytest.mark.slow  # seconds of one test: the full suite runs it, the quick loop not
def test_console_script_end_to_end(tmp_path: Path) -> None:
    exe = shutil.which("roadload")
    assert exe, "the roadload console script is not installed"
    out = tmp_path / "r.json"
    proc = subprocess.run(
        [exe, "campaign", "run", "--region", "A", *SIZES, "--workers", "2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "wrote" in proc.stdout and out.exists()
    bad = subprocess.run(
        [exe, "campaign", "run", "--out", str(out), "--workers", "0"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_numerical_commands_do_not_load_the_service(tmp_path: Path) -> None:
    """ARCHITECTURE.md: the CLI imports the service and worker only inside those commands."""
    code = (
        "import sys\n"
        "from roadload_cli.main import main\n"
        f"code = main(['road', 'generate', '--s0', '1e-4', '--length-km', '0.2', '--out', "
        f"{str(tmp_path / 'p.csv')!r}])\n"
        "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'fastapi', 'sqlalchemy', "
        "'celery', 'uvicorn', 'roadload_service', 'roadload_worker', 'plotly'})\n"
        "print(code, ','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[-2].strip() == "0", out.stdout
