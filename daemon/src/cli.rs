//! The command line of `hvla`: one binary, one subcommand per mode.

use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use hvla_drivers::protocol::{FirmwareProfile, FirmwareVersion};

use crate::{
    calibrate_cmd, can_dump, can_tool, check_cmd, commission_cmd, ctl_cmd, dataset_cmd, mock_cmd, run_cmd,
    scenario_cmd, teleop_cmd,
};

/// hvla: the on-robot runtime for the H-VLA policy on AgileX PiPER arms.
#[derive(Debug, Parser)]
#[command(name = "hvla", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the arms with the policy (deployment). Without CONFIG: simulated arms in-process and the demo policy.
    ///
    /// Enables both arms from where they are (nothing moves before Holding), runs the policy at 200 Hz
    /// through the safety layer, and on Ctrl-C / SIGTERM (or the end of the demo script, or --duration-s)
    /// stops, parks, disables and exits 0. Exit 3: the arms are still powered (a fault, or parking
    /// failed); exit 1: it could not start (the message says why).
    Run(run_cmd::RunArgs),
    /// Teleoperation: the leader arms drive the followers through hvla's safety layer (four buses). Without CONFIG:
    /// a demo on simulated arms and leaders.
    ///
    /// Each follower engages only when its leader is within teleop.engage_tol_rad of it (`hvla ctl align` moves it
    /// there at ≤ 0.3 rad/s); a stale or jumping leader stops and disengages its follower (`hvla ctl engage` arms it
    /// again). With teleop.topology = "shared_bus" (the firmware-teleop wiring) hvla only listens and says that its
    /// safety does not apply. Ctrl-C / SIGTERM park, disable and exit 0; exit 3: the arms are still powered.
    Teleop(teleop_cmd::TeleopArgs),
    /// Tools for people debugging a PiPER CAN bus.
    #[command(subcommand)]
    Can(CanCommand),
    /// Simulated PiPER arms (two followers, two leaders) served over socketcand on the wall clock.
    ///
    /// Prints `listening on ADDR` on stdout, then serves the channels can_left, can_right,
    /// can_left_ld and can_right_ld until Ctrl-C or SIGTERM. Reach it with
    /// `socketcand://127.0.0.1:29536/can_left` (hvla), or python-can / the official SDK with
    /// bustype "socketcand" and CAN_CONFIG='{"host": "127.0.0.1", "port": 29536}'.
    Mock(mock_cmd::MockArgs),
    /// Validate a config and print what it resolves to (every default filled in, the derived values).
    ///
    /// Without CONFIG: the compiled-in default (in-process simulated arms, demo policy). Prints the
    /// resolved config as TOML on stdout, exit 0; on a problem prints each as `key = value is not
    /// allowed: expected …` on stderr, exit 1.
    Check(check_cmd::CheckArgs),
    /// Control a running `hvla run` through its operator socket: status, start, stop, estop, reset, confirm,
    /// park, speed SCALE.
    ///
    /// Sends one request to $XDG_RUNTIME_DIR/hvla.sock (or --socket PATH) and prints the reply: status as pretty
    /// JSON, a command's detail, on stdout. Exit 0: ok; 1: refused or failed (the reason on stderr); 2: no daemon
    /// answers at the socket.
    Ctl(ctl_cmd::CtlArgs),
    /// A deterministic simulated run of the whole daemon from a scenario file (SPEC section 9), with its report.
    ///
    /// `hvla scenario FILE --report OUT.json [--check]`: the world, initial pose, policy, faults and operator
    /// commands of FILE in simulated time; the report as JSON; --check compares it with the file's [expect]
    /// (exit 1 naming each unmet expectation). `hvla scenario --library DIR [--safety-md SAFETY.md]` runs every
    /// scenario of DIR.
    Scenario(scenario_cmd::ScenarioArgs),
    /// The third-person camera's extrinsics (and the right base) from gripper points clicked in its images.
    ///
    /// `hvla calibrate CONFIG CORRESPONDENCES`: the correspondences file is JSON lines, one per clicked
    /// marker: {"arm": "left"|"right", "u_px": U, "v_px": V, "q_rad": [6 firmware angles]} (or "point_base_m":
    /// [x, y, z] in the arm's base frame instead of q_rad). Prints each point's reprojection error and each
    /// arm's RMS, writes cam_T_world and the right arm's world_T_base into the calibration file CONFIG
    /// includes (comments and other keys kept; the left base defines the world and is kept), checks that it
    /// loads, and prints the calibration hash. `hvla calibrate annotate IMAGES_DIR --listen 127.0.0.1:PORT`
    /// serves the click helper.
    Calibrate(calibrate_cmd::CalibrateArgs),
    /// Checks of one real arm that settle the protocol's VERIFY items into firmware_profile.toml.
    ///
    /// `hvla commission --arm left [CONFIG] [--allow-motion] [--allow-flash-write] [--out PATH]`: reads first
    /// (firmware, feedback and leader rates, limits, zero variant, joint-vs-motor offsets); the unit check writes
    /// flash (0x475, 0x477 factory limits) only with --allow-flash-write or a y/N answer, after recording the
    /// current limits, and writes them back, verified; the J6 step moves the arm (10 % speed, from the measured
    /// pose and back) only with --allow-motion or a y/N answer. Skipped steps leave their items verified = false
    /// with the reason. Exit 0: the profile's path on stdout; exit 1: refused, with the named reason.
    Commission(commission_cmd::CommissionArgs),
    /// Tools for recorded LeRobot v3.0 datasets: check, label (new calibration), project (marks on frames), export.
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCommand),
}

#[derive(Debug, Subcommand)]
pub enum CanCommand {
    /// Decode frames given as candump's compact `ID#HEXDATA` (arguments, or one per line on stdin) into JSON lines.
    ///
    /// Each output line answers the input line at the same position: a decoded object, or
    /// {"error": ..., "input": ...}. Exits 1 if any line failed.
    Decode(DecodeArgs),
    /// Encode JSON objects as `hvla can decode` prints them (arguments, or one per line on stdin) into `ID#HEXDATA`.
    ///
    /// `*_raw` fields win over physical ones, so decode → encode reproduces every frame exactly; an
    /// object without raw fields is checked against what the protocol allows. Exits 1 if any line failed.
    Encode(EncodeArgs),
    /// Print a live bus as JSON lines (the objects of `decode`, with the receive time `t_s`), and
    /// per-ID rates, counters and bus state changes on stderr.
    ///
    /// Ends after --count frames or --duration-s seconds, on Ctrl-C, or (exit 1) when a socketcand
    /// connection is lost.
    Dump(can_dump::DumpArgs),
}

/// Options shared by decode and encode.
#[derive(Debug, Args)]
pub struct ProtocolArgs {
    /// Firmware version of the arm, e.g. S-V1.8-8 (selects the newer MIT frame layout). Default: the
    /// layout the official SDK speaks (8-bit MIT torque with CRC).
    #[arg(long, value_name = "VERSION")]
    pub firmware: Option<FirmwareVersion>,
}

impl ProtocolArgs {
    pub fn profile(&self) -> FirmwareProfile {
        self.firmware.map_or(FirmwareProfile::SDK_DEFAULT, FirmwareProfile::for_version)
    }
}

#[derive(Debug, Args)]
pub struct DecodeArgs {
    #[command(flatten)]
    pub protocol: ProtocolArgs,
    /// Frames such as `2A5#00015F90FFFFFFFF`; with none, reads lines from stdin. A candump -L line
    /// (`(1700000000.000000) can_left 2A5#...`) is accepted too.
    pub frames: Vec<String>,
}

#[derive(Debug, Args)]
pub struct EncodeArgs {
    #[command(flatten)]
    pub protocol: ProtocolArgs,
    /// JSON objects; with none, reads lines from stdin.
    pub objects: Vec<String>,
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> ExitCode {
    match cli.command {
        Command::Can(CanCommand::Decode(args)) => {
            let profile = args.protocol.profile();
            can_tool::run_lines(&args.frames, |line| can_tool::decode_line(line, &profile))
        }
        Command::Can(CanCommand::Encode(args)) => {
            let profile = args.protocol.profile();
            can_tool::run_lines(&args.objects, |line| can_tool::encode_line(line, &profile))
        }
        Command::Can(CanCommand::Dump(args)) => can_dump::run(&args),
        Command::Run(args) => run_cmd::run(&args),
        Command::Teleop(args) => teleop_cmd::run(&args),
        Command::Mock(args) => mock_cmd::run(&args),
        Command::Check(args) => check_cmd::run(&args),
        Command::Ctl(args) => ctl_cmd::run(&args),
        Command::Scenario(args) => scenario_cmd::run(&args),
        Command::Calibrate(args) => calibrate_cmd::run(&args),
        Command::Commission(args) => commission_cmd::run(&args),
        Command::Dataset(command) => dataset_cmd::run(&command),
    }
}
