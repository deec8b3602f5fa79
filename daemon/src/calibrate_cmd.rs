//! `hvla calibrate`: the third-person camera's extrinsics and the right base from clicked gripper points (the paper's PnP self-calibration), written into `calibration.toml`; `hvla calibrate annotate` is the click helper.
//!
//! `hvla calibrate CONFIG CORRESPONDENCES` reads the config (for the arm model, the TCP offset, the intrinsics
//! and the current calibration), a JSON-lines file of correspondences, computes each marker point by forward
//! kinematics in its arm's base frame, solves [`hvla_policy::pnp::solve_two_arm_pnp`] and prints every
//! point's reprojection error and each arm's RMS. It then writes `cam_T_world` and the right arm's
//! `world_T_base` into the calibration file the config includes (or the config's inline `[calibration]`),
//! editing only those keys with `toml_edit` so the file's comments and other keys stay, loads the config back
//! to prove it, and prints the [`calibration_hash`].
//!
//! The world frame: PnP sees only the arms, so it finds the left base in the camera and the right base in the
//! left base. The world stays what the file says it is: the left arm's `world_T_base` is kept (it places the
//! table and the workspace boxes), `cam_T_world = cam_T_left_base · left_base_T_world` and
//! `world_T_right_base = world_T_left_base · left_base_T_right_base`. With points of one arm only, that arm
//! alone gives `cam_T_world` and the other base is kept.
//!
//! The correspondences file, one JSON object per line (`#` lines and blank lines are skipped):
//! `{"arm": "left", "u_px": 312.4, "v_px": 201.0, "q_rad": [6 firmware angles]}` (the marker by FK), or
//! `"point_base_m": [x, y, z]` instead of `q_rad` (the marker already in the arm's base frame); `"image"`
//! optionally names the picture it was clicked in. Pixel (u, v) has its centre at integer (u, v), u the
//! column. The marker is the gripper TCP (`kinematics.tcp_offset_m` along the flange z) unless
//! `--marker-flange-m X,Y,Z` places it in the flange (link6) frame.
//!
//! Collecting correspondences by driving the arms through scripted waypoints (`hvla calibrate collect`) needs
//! the daemon's control loop and is not here: record the joint angles beside each image and click them with
//! `hvla calibrate annotate`.

// Frame names follow `a_T_b` (SPEC §3); the capital `T` is deliberate.
#![allow(non_snake_case)]

pub mod annotate;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Subcommand};
use hvla_policy::pnp::{Correspondence, PinholeIntrinsics, PlumbBob, Residuals, solve_pnp, solve_two_arm_pnp};
use hvla_safety::kinematics::{ArmModel, ArmSide, ZeroVariant};
use nalgebra::{Isometry3, Point3};
use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::config::{Config, PoseConfig};

/// `hvla calibrate`.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CalibrateArgs {
    #[command(subcommand)]
    pub command: Option<CalibrateCommand>,
    #[command(flatten)]
    pub solve: SolveArgs,
}

#[derive(Debug, Subcommand)]
pub enum CalibrateCommand {
    /// Serve a page on loopback that shows each PNG of IMAGES_DIR; a click records `u v` of the chosen arm's
    /// marker as one line of the correspondences file.
    ///
    /// Prints `listening on http://ADDR/` on stdout. Put the joint angles of each image beside it as
    /// NAME.png.json, `{"q_rad": {"left": [...], "right": [...]}}`, and each click's line carries the
    /// clicked arm's angles, ready for `hvla calibrate CONFIG FILE`. Ctrl-C ends it.
    Annotate(annotate::AnnotateArgs),
}

/// Solving and writing.
#[derive(Debug, Args)]
pub struct SolveArgs {
    /// The daemon config (its `include`d calibration.toml is the file written).
    pub config: Option<PathBuf>,
    /// The correspondences file, JSON lines (the format is described above).
    pub correspondences: Option<PathBuf>,
    /// Intrinsics to solve with instead of the config's `cam_high`: a TOML file with fx_px, fy_px, cx_px, cy_px
    /// and optionally a [distortion] table (k1, k2, p1, p2, k3: plumb-bob, for pixels of a distorted image), or
    /// a calibration.toml (its cam_high). Not written.
    #[arg(long, value_name = "FILE")]
    pub intrinsics: Option<PathBuf>,
    /// The arms' firmware version (its J2/J3 zero), e.g. S-V1.8-6. Default: `[mock] firmware` when the config's
    /// buses are in-process; required otherwise.
    #[arg(long, value_name = "VERSION")]
    pub firmware: Option<String>,
    /// The marker's centre in the flange (link6) frame, m. Default: the TCP, 0 0 kinematics.tcp_offset_m.
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',', allow_negative_numbers = true)]
    pub marker_flange_m: Option<Vec<f64>>,
    /// Solve and print, write nothing.
    #[arg(long)]
    pub dry_run: bool,
}

/// Runs `hvla calibrate`.
pub fn run(args: &CalibrateArgs) -> ExitCode {
    let result = match &args.command {
        Some(CalibrateCommand::Annotate(a)) => annotate::run(a),
        None => run_solve(&args.solve),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("hvla calibrate: {message}");
            ExitCode::FAILURE
        }
    }
}

/// The calibration's identity for episode metadata: `sha256:` and the hex SHA-256 of the `[calibration]`
/// values as canonical JSON (fixed key order, shortest round-trip floats). The values, not the file: a comment
/// or a reformatting does not change it, any number does.
pub fn calibration_hash(config: &Config) -> String {
    // A derived `Serialize` of plain numbers and nested structs does not fail.
    let canonical = serde_json::to_string(&config.calibration).unwrap_or_default();
    let digest = Sha256::digest(canonical.as_bytes());
    let mut out = String::with_capacity(7 + 64);
    out.push_str("sha256:");
    for b in digest {
        let _ = write!(out, "{b:02x}");
    }
    out
}

/// One line of the correspondences file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Line {
    arm: String,
    u_px: f64,
    v_px: f64,
    q_rad: Option<[f64; 6]>,
    point_base_m: Option<[f64; 3]>,
    image: Option<String>,
}

/// A parsed correspondence with where it came from.
#[derive(Debug, Clone)]
pub struct Observation {
    pub arm: ArmSide,
    /// 1-based line in the file.
    pub line: usize,
    pub image: Option<String>,
    pub correspondence: Correspondence,
}

/// Where the marker is: FK of the flange, then this point in it.
#[derive(Debug, Clone, Copy)]
pub struct MarkerModel<'a> {
    pub model: &'a ArmModel,
    pub marker_flange_m: [f64; 3],
}

/// Parses the correspondences file: every bad line named (line number, what is wrong, what to do).
pub fn parse_correspondences(text: &str, marker: &MarkerModel) -> Result<Vec<Observation>, String> {
    let mut out = Vec::new();
    let mut problems = Vec::new();
    let limits = marker.model.limits();
    for (i, raw) in text.lines().enumerate() {
        let n = i + 1;
        let raw = raw.trim();
        if raw.is_empty() || raw.starts_with('#') {
            continue;
        }
        let line: Line = match serde_json::from_str(raw) {
            Ok(l) => l,
            Err(e) => {
                problems.push(format!(
                    "line {n}: {e} (expected {{\"arm\": \"left\"|\"right\", \"u_px\": U, \"v_px\": V, \"q_rad\": [6 \
                     angles] or \"point_base_m\": [x, y, z]}})"
                ));
                continue;
            }
        };
        let arm = match line.arm.as_str() {
            "left" => ArmSide::Left,
            "right" => ArmSide::Right,
            other => {
                problems.push(format!("line {n}: arm \"{other}\" is not \"left\" or \"right\""));
                continue;
            }
        };
        let point_m = match (line.q_rad, line.point_base_m) {
            (Some(q), None) => {
                let bad: Vec<String> = (0..6)
                    .filter(|&j| {
                        !(q[j].is_finite() && q[j] >= limits.lower_rad[j] - 1e-6 && q[j] <= limits.upper_rad[j] + 1e-6)
                    })
                    .map(|j| {
                        format!(
                            "q_rad[{j}] = {} outside [{:.4}, {:.4}]",
                            q[j], limits.lower_rad[j], limits.upper_rad[j]
                        )
                    })
                    .collect();
                if !bad.is_empty() {
                    problems.push(format!(
                        "line {n}: {}: joint limits are firmware angles in rad (degrees, or angles of another zero?)",
                        bad.join(", ")
                    ));
                    continue;
                }
                marker.model.base_T_flange(&q) * Point3::from(marker.marker_flange_m)
            }
            (None, Some(p)) => Point3::from(p),
            (None, None) => {
                problems.push(format!(
                    "line {n}{}: neither q_rad nor point_base_m: add the {} arm's joint angles at that image (beside \
                     the image as NAME.png.json for `hvla calibrate annotate`)",
                    line.image.as_deref().map(|s| format!(" (image {s})")).unwrap_or_default(),
                    line.arm
                ));
                continue;
            }
            (Some(_), Some(_)) => {
                problems.push(format!("line {n}: both q_rad and point_base_m: give one"));
                continue;
            }
        };
        out.push(Observation {
            arm,
            line: n,
            image: line.image,
            correspondence: Correspondence { point_m, pixel_px: [line.u_px, line.v_px] },
        });
    }
    if problems.is_empty() { Ok(out) } else { Err(problems.join("\n")) }
}

/// The optional `[distortion]` of an intrinsics file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DistortionFile {
    k1: f64,
    k2: f64,
    p1: f64,
    p2: f64,
    #[serde(default)]
    k3: f64,
}

/// An intrinsics file of its own.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct IntrinsicsFile {
    fx_px: f64,
    fy_px: f64,
    cx_px: f64,
    cy_px: f64,
    distortion: Option<DistortionFile>,
}

/// The config's `cam_high` as PnP intrinsics (undistorted: the config's are of the undistorted image).
pub fn config_intrinsics(config: &Config) -> PinholeIntrinsics {
    let c = &config.calibration.cam_high;
    PinholeIntrinsics::new(c.fx_px, c.fy_px, c.cx_px, c.cy_px)
}

/// Reads `--intrinsics`: its own format, or a calibration file's `cam_high`.
pub fn read_intrinsics(path: &Path) -> Result<PinholeIntrinsics, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| format!("{} is not TOML: {e}", path.display()))?;
    let cam_high = table.get("calibration").and_then(|c| c.get("cam_high"));
    let file: IntrinsicsFile = match cam_high {
        Some(c) => {
            let c = c.as_table().ok_or_else(|| format!("{}: calibration.cam_high is not a table", path.display()))?;
            let num = |k: &str| {
                c.get(k)
                    .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                    .ok_or_else(|| format!("{}: calibration.cam_high.{k} is missing or not a number", path.display()))
            };
            IntrinsicsFile {
                fx_px: num("fx_px")?,
                fy_px: num("fy_px")?,
                cx_px: num("cx_px")?,
                cy_px: num("cy_px")?,
                distortion: None,
            }
        }
        None => toml::from_str(&text).map_err(|e| {
            format!(
                "{} is not an intrinsics file: {e}(expected fx_px, fy_px, cx_px, cy_px and optionally [distortion] \
                 k1 k2 p1 p2 k3, or a calibration.toml)",
                path.display()
            )
        })?,
    };
    Ok(PinholeIntrinsics {
        fx_px: file.fx_px,
        fy_px: file.fy_px,
        cx_px: file.cx_px,
        cy_px: file.cy_px,
        distortion: file.distortion.map(|d| PlumbBob { k1: d.k1, k2: d.k2, p1: d.p1, p2: d.p2, k3: d.k3 }),
    })
}

/// The new workcell: what is written.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationResult {
    pub cam_T_world: Isometry3<f64>,
    /// Left, right (the left is kept as it was: it defines the world).
    pub world_T_base: [Isometry3<f64>; 2],
    /// Per arm, `None` for an arm without points.
    pub residuals: [Option<Residuals>; 2],
}

/// Solves the correspondences against the config's current world (see the module doc).
pub fn solve(
    config: &Config,
    observations: &[Observation],
    intrinsics: &PinholeIntrinsics,
) -> Result<CalibrationResult, String> {
    let of = |arm: ArmSide| -> Vec<Correspondence> {
        observations.iter().filter(|o| o.arm == arm).map(|o| o.correspondence).collect()
    };
    let (left, right) = (of(ArmSide::Left), of(ArmSide::Right));
    let world_T_left = config.world_T_base(ArmSide::Left);
    let world_T_right = config.world_T_base(ArmSide::Right);
    let hint = "; see `hvla calibrate --help` for the file's format";
    match (left.is_empty(), right.is_empty()) {
        (true, true) => Err(format!("the correspondences file has no points{hint}")),
        (false, false) => {
            let s = solve_two_arm_pnp(&left, &right, intrinsics).map_err(|e| e.to_string())?;
            let [l, r] = s.residuals;
            Ok(CalibrationResult {
                cam_T_world: s.cam_T_world * world_T_left.inverse(),
                world_T_base: [world_T_left, world_T_left * s.left_base_T_right_base],
                residuals: [Some(l), Some(r)],
            })
        }
        (false, true) => {
            let s = solve_pnp(&left, intrinsics).map_err(|e| format!("left arm: {e}"))?;
            Ok(CalibrationResult {
                cam_T_world: s.cam_T_world * world_T_left.inverse(),
                world_T_base: [world_T_left, world_T_right],
                residuals: [Some(s.residuals), None],
            })
        }
        (true, false) => {
            let s = solve_pnp(&right, intrinsics).map_err(|e| format!("right arm: {e}"))?;
            Ok(CalibrationResult {
                cam_T_world: s.cam_T_world * world_T_right.inverse(),
                world_T_base: [world_T_left, world_T_right],
                residuals: [None, Some(s.residuals)],
            })
        }
    }
}

/// Where a config's calibration lives: the included file, or the main file's inline table.
pub fn calibration_path(config_path: &Path) -> Result<PathBuf, String> {
    let text =
        std::fs::read_to_string(config_path).map_err(|e| format!("cannot read {}: {e}", config_path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).map_err(|e| format!("{} is not TOML: {e}", config_path.display()))?;
    match table.get("include").and_then(|v| v.as_str()) {
        Some(name) => {
            let dir = config_path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
            Ok(dir.join(name))
        }
        None => Ok(config_path.to_path_buf()),
    }
}

/// A pose as toml_edit items: the rotation one row per line (as the shipped file writes it).
fn set_pose(doc: &mut toml_edit::DocumentMut, keys: &[&str], pose: &PoseConfig) -> Result<(), String> {
    let mut item = doc.as_item_mut();
    for key in keys {
        let table = item.as_table_like_mut().ok_or_else(|| format!("{} is not a table", keys.join(".")))?;
        if table.get(key).is_none() {
            table.insert(key, toml_edit::table());
        }
        item = table.get_mut(key).ok_or_else(|| format!("cannot create {}", keys.join(".")))?;
    }
    let table = item.as_table_like_mut().ok_or_else(|| format!("{} is not a table", keys.join(".")))?;
    let mut rows = toml_edit::Array::new();
    for row in &pose.rotation {
        let mut r: toml_edit::Array = row.iter().copied().collect();
        r.decor_mut().set_prefix("\n    ");
        rows.push_formatted(toml_edit::Value::Array(r));
    }
    rows.set_trailing("\n");
    rows.set_trailing_comma(true);
    let translation: toml_edit::Array = pose.translation_m.iter().copied().collect();
    // Keep each key's own decoration (a comment above it stays where it was).
    for (key, value) in [("rotation", rows), ("translation_m", translation)] {
        match table.get_mut(key).and_then(|i| i.as_value_mut()) {
            Some(v) => {
                let decor = v.decor().clone();
                *v = toml_edit::Value::Array(value);
                *v.decor_mut() = decor;
            }
            None => {
                table.insert(key, toml_edit::Item::Value(toml_edit::Value::Array(value)));
            }
        }
    }
    Ok(())
}

/// The calibration file's text with the result's poses in it, everything else as it was.
pub fn edited_calibration(text: &str, result: &CalibrationResult) -> Result<String, String> {
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e| format!("not TOML: {e}"))?;
    set_pose(&mut doc, &["calibration", "cam_T_world"], &PoseConfig::from_isometry(&result.cam_T_world))?;
    set_pose(&mut doc, &["calibration", "right", "world_T_base"], &PoseConfig::from_isometry(&result.world_T_base[1]))?;
    Ok(doc.to_string())
}

fn zero_variant(config: &Config, firmware: Option<&str>) -> Result<ZeroVariant, String> {
    let version = match (firmware, config.in_process()) {
        (Some(v), _) => v.to_string(),
        (None, true) => config.mock.firmware.clone().unwrap_or_else(|| "S-V1.8-6".to_string()),
        (None, false) => {
            return Err("pass --firmware VERSION (the arms' 0x4AF version, e.g. S-V1.8-6; `hvla can dump` shows it): \
                        it selects the J2/J3 zero the joint angles were recorded in"
                .to_string());
        }
    };
    let version: hvla_safety::firmware::FirmwareVersion = version.parse().map_err(|e| format!("--firmware: {e}"))?;
    Ok(ZeroVariant::for_firmware(version))
}

/// Translation (m) and rotation (rad) between two poses.
fn pose_change(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    ((a.translation.vector - b.translation.vector).norm(), (a.rotation * b.rotation.inverse()).angle())
}

/// The report printed on stdout.
pub fn report(observations: &[Observation], result: &CalibrationResult, before: &Config) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "arm    line  u_px      v_px      error_px  image");
    for arm in ArmSide::BOTH {
        let Some(res) = &result.residuals[arm.index()] else { continue };
        let obs = observations.iter().filter(|o| o.arm == arm);
        for (o, e) in obs.zip(&res.errors_px) {
            let [u, v] = o.correspondence.pixel_px;
            let name = if arm == ArmSide::Left { "left" } else { "right" };
            let _ = writeln!(
                out,
                "{name:<6} {:<5} {u:<9.2} {v:<9.2} {e:<9.3} {}",
                o.line,
                o.image.as_deref().unwrap_or("-")
            );
        }
    }
    for arm in ArmSide::BOTH {
        let name = if arm == ArmSide::Left { "left" } else { "right" };
        match &result.residuals[arm.index()] {
            Some(r) => {
                let _ = writeln!(
                    out,
                    "{name} arm: {} points, RMS {:.3} px, max {:.3} px",
                    r.errors_px.len(),
                    r.rms_px,
                    r.max_px
                );
            }
            None => {
                let _ = writeln!(out, "{name} arm: no points; its world_T_base is kept");
            }
        }
    }
    let (dt, dr) = pose_change(&result.cam_T_world, &before.cam_T_world());
    let t = result.cam_T_world.translation.vector;
    let _ = writeln!(
        out,
        "cam_T_world: translation [{:.4}, {:.4}, {:.4}] m ({:.1} mm / {:.3}° from the previous calibration)",
        t.x,
        t.y,
        t.z,
        dt * 1e3,
        dr.to_degrees()
    );
    let (dt, dr) = pose_change(&result.world_T_base[1], &before.world_T_base(ArmSide::Right));
    let t = result.world_T_base[1].translation.vector;
    let _ = writeln!(
        out,
        "right world_T_base: translation [{:.4}, {:.4}, {:.4}] m ({:.1} mm / {:.3}° from the previous calibration)",
        t.x,
        t.y,
        t.z,
        dt * 1e3,
        dr.to_degrees()
    );
    out
}

fn run_solve(args: &SolveArgs) -> Result<(), String> {
    let (Some(config_path), Some(corr_path)) = (&args.config, &args.correspondences) else {
        return Err("usage: hvla calibrate CONFIG CORRESPONDENCES [--intrinsics FILE] [--firmware VERSION] \
                    [--marker-flange-m X,Y,Z] [--dry-run], or hvla calibrate annotate IMAGES_DIR --listen ADDR"
            .to_string());
    };
    let config = Config::load(config_path).map_err(|e| e.to_string())?;
    let variant = zero_variant(&config, args.firmware.as_deref())?;
    let model = config.arm_model(variant).map_err(|e| format!("the arm model did not load: {e}"))?;
    let marker_flange_m = match &args.marker_flange_m {
        Some(v) => match v[..] {
            [x, y, z] if v.iter().all(|c| c.is_finite() && c.abs() < 1.0) => [x, y, z],
            _ => return Err(format!("--marker-flange-m {v:?}: three numbers in m, X,Y,Z, within 1 m of the flange")),
        },
        None => [0.0, 0.0, config.kinematics.tcp_offset_m],
    };
    let intrinsics = match &args.intrinsics {
        Some(path) => read_intrinsics(path)?,
        None => config_intrinsics(&config),
    };
    let text = std::fs::read_to_string(corr_path).map_err(|e| format!("cannot read {}: {e}", corr_path.display()))?;
    let observations = parse_correspondences(&text, &MarkerModel { model: &model, marker_flange_m })
        .map_err(|e| format!("{}:\n{e}", corr_path.display()))?;
    let result = solve(&config, &observations, &intrinsics)?;
    print!("{}", report(&observations, &result, &config));
    if args.dry_run {
        println!("--dry-run: nothing written");
        return Ok(());
    }

    let cal_path = calibration_path(config_path)?;
    let before = std::fs::read_to_string(&cal_path).map_err(|e| format!("cannot read {}: {e}", cal_path.display()))?;
    let after = edited_calibration(&before, &result).map_err(|e| format!("{}: {e}", cal_path.display()))?;
    write_atomically(&cal_path, &after)?;
    // Prove the written file loads; put the old one back if it does not.
    let loaded = match Config::load(config_path) {
        Ok(c) => c,
        Err(e) => {
            let _ = write_atomically(&cal_path, &before);
            return Err(format!("the written calibration did not load ({e}); {} is unchanged", cal_path.display()));
        }
    };
    println!("wrote {}", cal_path.display());
    println!("calibration_hash {}", calibration_hash(&loaded));
    Ok(())
}

/// Writes `text` to a temporary file beside `path`, then renames it over `path` (never a half-written file).
fn write_atomically(path: &Path, text: &str) -> Result<(), String> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.hvla-calibrate.tmp"));
    std::fs::write(&tmp, text).map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("cannot replace {}: {e}", path.display()))
}
