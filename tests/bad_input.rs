//! Every class of bad input ends with exit code 2, a message naming the key
//! (and, where it applies, the value and the valid range), no panic, and
//! nothing written.

use std::path::Path;
use std::process::Command;

fn dilatant(args: &[&str], dir: &Path) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dilatant"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "panic: {stderr}");
    (out.status.code().unwrap_or(-1), stderr)
}

/// (name, case text, --set overrides, fragments the message must contain)
const CASES: &[(&str, &str, &[&str], &[&str])] = &[
    (
        "toml syntax",
        "[bed\nphi0 = 0.59\n",
        &[],
        &["case.toml:1:", "invalid TOML"],
    ),
    (
        "unterminated string",
        "name = \"abc\n",
        &[],
        &["invalid TOML"],
    ),
    (
        "unknown top key",
        "slope = 25\n",
        &[],
        &["unknown key `slope`"],
    ),
    (
        "misspelt key",
        "[physics]\nslop_deg = 25\n",
        &[],
        &[":2:", "did you mean `slope_deg`"],
    ),
    (
        "unknown table",
        "[phyiscs]\nslope_deg = 25\n",
        &[],
        &["did you mean `physics`"],
    ),
    (
        "wrong type",
        "[physics]\nslope_deg = \"steep\"\n",
        &[],
        &["physics.slope_deg", ":2:"],
    ),
    (
        "wrong type int",
        "[mesh]\ncells_y = 2.5\n",
        &[],
        &["mesh.cells_y"],
    ),
    (
        "negative cells",
        "[mesh]\ncells_y = -4\n",
        &[],
        &["mesh.cells_y"],
    ),
    (
        "zero cells",
        "[mesh]\ncells_y = 0\n",
        &[],
        &["mesh.cells_y", "valid"],
    ),
    (
        "mesh too coarse",
        "[mesh]\ncells_y = 30\n",
        &[],
        &["mesh.cells_y", "too coarse", "need at least"],
    ),
    (
        "unknown x boundary",
        "[mesh]\nx_boundary = \"wall\"\n",
        &[],
        &["mesh.x_boundary", "periodic", "walls"],
    ),
    (
        "a box of one cell",
        "[mesh]\nx_boundary = \"walls\"\ncells_x = 1\n",
        &[],
        &["mesh.cells_x", "at least 2"],
    ),
    (
        "too many cells",
        "[mesh]\ncells_x = 100000\ncells_y = 1000\n",
        &[],
        &["mesh.cells_x", "more than"],
    ),
    (
        "x grading out of range",
        "[mesh]\ngrading_x = 0\n",
        &[],
        &["mesh.grading_x", "valid"],
    ),
    (
        "fine layer without its cells",
        "[mesh]\nfine_height = 0.008\n",
        &[],
        &["mesh.fine_cells", "valid"],
    ),
    (
        "fine layer as tall as the column",
        "[mesh]\nfine_height = 0.03\nfine_cells = 100\n",
        &[],
        &["mesh.fine_height", "valid"],
    ),
    (
        "fine layer and grading",
        "[mesh]\nfine_height = 0.008\nfine_cells = 40\ncells_y = 80\ngrading = 10\n",
        &[],
        &["mesh.grading", "leave mesh.grading at 1"],
    ),
    (
        "too few cells above a fine layer",
        "[mesh]\nfine_height = 0.008\nfine_cells = 60\ncells_y = 64\n",
        &[],
        &["mesh.cells_y", "grow by", "valid: 74 to 224"],
    ),
    (
        "too many cells above a fine layer",
        "[mesh]\nfine_height = 0.008\nfine_cells = 10\ncells_y = 250\n",
        &[],
        &["mesh.cells_y", "cannot grow", "valid: 18 to 37"],
    ),
    (
        "unknown linear solver",
        "[solver]\nlinear = \"lu\"\n",
        &[],
        &["solver.linear", "direct"],
    ),
    (
        "phi0 at rcp",
        "[bed]\nphi0 = 0.625\n",
        &[],
        &["bed.phi0", "0.625", "valid"],
    ),
    (
        "phi0 above rcp",
        "[bed]\nphi0 = 0.7\n",
        &[],
        &["bed.phi0", "0.7"],
    ),
    (
        "phi0 unreachable",
        "[bed]\nphi0 = 0.61\n",
        &[],
        &["bed.phi0", "cannot be reached"],
    ),
    (
        "both phi0 and phi_pl0",
        "[bed]\nphi0 = 0.58\nphi_pl0 = 0.55\n",
        &[],
        &["either"],
    ),
    (
        "phi_pl0 range",
        "[bed]\nphi_pl0 = 0.6\n",
        &[],
        &["bed.phi_pl0", "valid"],
    ),
    (
        "negative viscosity",
        "[physics]\nnu_f = -1e-4\n",
        &[],
        &["physics.nu_f", "valid numbers in [1e-6, 0.001]"],
    ),
    (
        "negative nu_max",
        "[physics]\nnu_max = -1\n",
        &[],
        &["physics.nu_max"],
    ),
    ("zero diameter", "[physics]\nd = 0\n", &[], &["physics.d"]),
    (
        "light grains",
        "[physics]\nrho_s = 900\n",
        &[],
        &["physics.rho_s"],
    ),
    (
        "slope range",
        "[physics]\nslope_deg = 95\n",
        &[],
        &["physics.slope_deg", "[0, 40]"],
    ),
    (
        "permeability",
        "[physics]\npermeability_factor = 0\n",
        &[],
        &["physics.permeability_factor"],
    ),
    (
        "nan value",
        "[physics]\nslope_deg = nan\n",
        &[],
        &["physics.slope_deg"],
    ),
    (
        "unknown closures",
        "closures = \"openfoam\"\n",
        &[],
        &["closures", "sedfoam"],
    ),
    (
        "unknown preset",
        "[rheology]\npreset = \"bagnold\"\n",
        &[],
        &["rheology.preset"],
    ),
    (
        "phi_c above rcp",
        "[rheology]\nphi_c = 0.63\n",
        &[],
        &["rheology.phi_c"],
    ),
    (
        "negative k1",
        "[dilatancy]\nk1 = -1\n",
        &[],
        &["dilatancy.k1"],
    ),
    ("negative end", "[time]\nend = -5\n", &[], &["time.end"]),
    (
        "negative profile time",
        "[time]\nprofiles = [-1.0]\n",
        &[],
        &["time.profiles"],
    ),
    (
        "absurd viscosity",
        "[physics]\nnu_f = 1e300\n",
        &[],
        &["physics.nu_f", "1e300", "valid"],
    ),
    (
        "printed closures with a fast shear pressure",
        "closures = \"paper\"\n[dilatancy]\nk2 = 30\n",
        &[],
        &["dilatancy.k2", "closures = \"paper\"", "[0, 10]", "sedfoam"],
    ),
    (
        "stiff viscosity cap",
        "[physics]\nnu_max = 50\n",
        &[],
        &["physics.nu_max", "[0.01, 10]"],
    ),
    (
        "name with a parent directory",
        "name = \"../../../x\"\n",
        &[],
        &["`name`", "one path component"],
    ),
    (
        "name with a slash",
        "name = \"a/b\"\n",
        &[],
        &["`name`", "one path component"],
    ),
    (
        "name with a backslash",
        "name = \"a\\\\b\"\n",
        &[],
        &["`name`", "one path component"],
    ),
    (
        "absolute name",
        "name = \"/tmp/x\"\n",
        &[],
        &["`name`", "one path component"],
    ),
    ("empty name", "name = \"\"\n", &[], &["`name`"]),
    ("name from --set", "", &["name=.."], &["--set", "`name`"]),
    (
        "bed above the domain",
        "[mesh]\nheight = 0.005\n",
        &[],
        &["bed.grain_volume"],
    ),
    (
        "tolerance",
        "[solver]\ntolerance = 0.5\n",
        &[],
        &["solver.tolerance"],
    ),
    (
        "grain volume",
        "[bed]\ngrain_volume = 0.02\n",
        &[],
        &["bed.grain_volume"],
    ),
    ("bad init", "[bed]\ninit = \"poured\"\n", &[], &["bed.init"]),
    (
        "set unknown key",
        "",
        &["physics.slop_deg=20"],
        &["--set", "did you mean"],
    ),
    ("set range", "", &["bed.phi0=0.63"], &["--set", "bed.phi0"]),
    (
        "set malformed",
        "",
        &["physics.slope_deg"],
        &["--set", "KEY=VALUE"],
    ),
    (
        "set through value",
        "",
        &["name.x=1"],
        &["--set", "`name`", "invalid type"],
    ),
];

#[test]
fn every_bad_input_class_is_reported_with_exit_code_2() {
    assert!(CASES.len() >= 25);
    let dir = tempfile::tempdir().unwrap();
    for (name, text, set, fragments) in CASES {
        let path = dir.path().join("case.toml");
        std::fs::write(&path, text).unwrap();
        for command in ["check", "run"] {
            let mut args = vec![command, "case.toml"];
            for s in *set {
                args.push("--set");
                args.push(s);
            }
            if command == "run" {
                args.extend(["--out", "out", "--quiet"]);
            }
            let (code, stderr) = dilatant(&args, dir.path());
            assert_eq!(code, 2, "{name} ({command}): exit {code}, stderr {stderr}");
            for f in *fragments {
                assert!(stderr.contains(f), "{name}: `{f}` missing from: {stderr}");
            }
            assert!(
                !dir.path().join("out").exists(),
                "{name}: bad input wrote outputs"
            );
        }
    }
}

#[test]
fn missing_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let (code, stderr) = dilatant(&["check", "nope.toml"], dir.path());
    assert_eq!(code, 2);
    assert!(stderr.contains("nope.toml") && stderr.contains("cannot read"));
}

#[test]
fn bad_input_leaves_previous_outputs_intact() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("summary.json"), "previous").unwrap();
    std::fs::write(dir.path().join("case.toml"), "[bed]\nphi0 = 0.9\n").unwrap();
    let (code, _) = dilatant(&["run", "case.toml", "--out", "out"], dir.path());
    assert_eq!(code, 2);
    assert_eq!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        "previous"
    );
}

#[test]
fn the_shipped_cases_are_valid() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for phi in ["0.562", "0.578", "0.583", "0.592"] {
        let case = format!("cases/fig2_phi0_{phi}.toml");
        let (code, stderr) = dilatant(&["check", &case], root);
        assert_eq!(code, 0, "{case}: {stderr}");
    }
}
