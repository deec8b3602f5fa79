//! Which `/dev/videoN` a camera is: by USB serial or USB port path through udev's `/dev/v4l/by-id` and `/dev/v4l/by-path` links.
//!
//! `/dev/videoN` numbers follow plug order, so cam_high and a wrist camera can swap between boots.
//! udev makes two stable names per V4L2 node:
//! - `/dev/v4l/by-id/usb-<vendor>_<model>_<serial>-video-index<k>`: follows the camera (its USB serial)
//!   wherever it is plugged. Cameras without a serial get `usb-<vendor>_<model>-video-index<k>`, and
//!   two identical cheap cameras may share a serial: then select by port.
//! - `/dev/v4l/by-path/<bus path>-usb-<port chain>:<config>.<interface>-video-index<k>` (e.g.
//!   `pci-0000:00:14.0-usb-0:3:1.0-video-index0`): follows the USB port, whatever camera is in it.
//!
//! Only `video-index0` is taken: uvcvideo also makes a metadata node (`video-index1`) per camera
//! that cannot stream pictures. A config names a camera as `serial:<serial>`, `port:<by-path name
//! without -video-index0>`, or a path (`/dev/v4l/by-…/…`, or `/dev/videoN` for a quick test).

use core::fmt;
use std::path::{Path, PathBuf};

/// Where udev puts the stable names.
pub const DEV_V4L: &str = "/dev/v4l";

const CAPTURE_SUFFIX: &str = "-video-index0";

/// How a config names a camera.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceSelector {
    /// The USB serial: the last `_` field of the by-id name.
    Serial(String),
    /// The by-path name without `-video-index0`: one physical USB port.
    Port(String),
    /// A device path, used as it is.
    Path(PathBuf),
}

impl DeviceSelector {
    /// `serial:<serial>`, `port:<port>` or an absolute path.
    pub fn parse(text: &str) -> Result<DeviceSelector, String> {
        let text = text.trim();
        let nonempty = |kind: &str, v: &str| {
            if v.is_empty() || v.contains('/') {
                Err(format!("camera device `{text}`: the {kind} must be non-empty and contain no `/`"))
            } else {
                Ok(v.to_string())
            }
        };
        if let Some(serial) = text.strip_prefix("serial:") {
            Ok(DeviceSelector::Serial(nonempty("serial", serial)?))
        } else if let Some(port) = text.strip_prefix("port:") {
            Ok(DeviceSelector::Port(nonempty("port", port.strip_suffix(CAPTURE_SUFFIX).unwrap_or(port))?))
        } else if text.starts_with('/') {
            Ok(DeviceSelector::Path(PathBuf::from(text)))
        } else {
            Err(format!(
                "camera device `{text}` is neither `serial:<serial>`, `port:<usb port path>` nor an absolute path \
                 (see `ls -l /dev/v4l/by-id /dev/v4l/by-path`)"
            ))
        }
    }
}

impl fmt::Display for DeviceSelector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSelector::Serial(s) => write!(f, "serial:{s}"),
            DeviceSelector::Port(p) => write!(f, "port:{p}"),
            DeviceSelector::Path(p) => write!(f, "{}", p.display()),
        }
    }
}

/// A V4L2 capture node and its stable names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListedCamera {
    /// The node the links point to (`/dev/videoN`).
    pub node: PathBuf,
    /// The by-id name, if udev made one.
    pub by_id: Option<String>,
    /// The serial as read from the by-id name (its last `_` field; for a camera without a serial that is the
    /// model's last word, which is why selecting by port exists).
    pub serial: Option<String>,
    /// The by-path name without `-video-index0`.
    pub port: Option<String>,
}

/// The serial in a by-id name `usb-<vendor>_<model>_<serial>-video-index0`.
fn serial_of(by_id_name: &str) -> Option<&str> {
    let id = by_id_name.strip_suffix(CAPTURE_SUFFIX)?;
    let (_, serial) = id.rsplit_once('_')?;
    (!serial.is_empty()).then_some(serial)
}

/// The capture-node link names in `dir` (sorted, so errors and listings are stable).
fn capture_links(dir: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(CAPTURE_SUFFIX))
        .collect();
    names.sort();
    names
}

/// Every capture node that has a stable name under `v4l_dir` (normally [`DEV_V4L`]); nodes whose link target is
/// gone are left out.
pub fn list_cameras(v4l_dir: &Path) -> Vec<ListedCamera> {
    let mut cameras: Vec<ListedCamera> = Vec::new();
    fn entry_for(cameras: &mut Vec<ListedCamera>, node: PathBuf) -> usize {
        if let Some(i) = cameras.iter().position(|c| c.node == node) {
            return i;
        }
        cameras.push(ListedCamera { node, by_id: None, serial: None, port: None });
        cameras.len() - 1
    }
    for name in capture_links(&v4l_dir.join("by-id")) {
        if let Ok(node) = std::fs::canonicalize(v4l_dir.join("by-id").join(&name)) {
            let i = entry_for(&mut cameras, node);
            cameras[i].serial = serial_of(&name).map(str::to_string);
            cameras[i].by_id = Some(name);
        }
    }
    for name in capture_links(&v4l_dir.join("by-path")) {
        if let Ok(node) = std::fs::canonicalize(v4l_dir.join("by-path").join(&name)) {
            let i = entry_for(&mut cameras, node);
            cameras[i].port = name.strip_suffix(CAPTURE_SUFFIX).map(str::to_string);
        }
    }
    cameras.sort_by(|a, b| a.node.cmp(&b.node));
    cameras
}

/// Where a selector led.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResolvedDevice {
    /// The node to open (`/dev/videoN`, symlinks resolved).
    pub node: PathBuf,
    /// The stable name it was found by (the path itself for [`DeviceSelector::Path`]).
    pub via: PathBuf,
}

/// The node `selector` names, looking under `v4l_dir` (normally [`DEV_V4L`]). The error says what is there.
pub fn resolve(selector: &DeviceSelector, v4l_dir: &Path) -> Result<ResolvedDevice, String> {
    let via = match selector {
        DeviceSelector::Path(p) => p.clone(),
        DeviceSelector::Port(port) => v4l_dir.join("by-path").join(format!("{port}{CAPTURE_SUFFIX}")),
        DeviceSelector::Serial(serial) => {
            let dir = v4l_dir.join("by-id");
            let matches: Vec<String> =
                capture_links(&dir).into_iter().filter(|n| serial_of(n) == Some(serial.as_str())).collect();
            match matches.as_slice() {
                [one] => dir.join(one),
                [] => return Err(format!("no camera with serial {serial}; {}", what_is_there(v4l_dir))),
                many => {
                    return Err(format!(
                        "{} cameras have serial {serial} ({}); select them by port instead (`port:…` from \
                         {}/by-path)",
                        many.len(),
                        many.join(", "),
                        v4l_dir.display()
                    ));
                }
            }
        }
    };
    match std::fs::canonicalize(&via) {
        Ok(node) => Ok(ResolvedDevice { node, via }),
        Err(e) => Err(format!("{} does not exist ({e}); {}", via.display(), what_is_there(v4l_dir))),
    }
}

/// "cameras here: …" for error messages.
fn what_is_there(v4l_dir: &Path) -> String {
    let cameras = list_cameras(v4l_dir);
    if cameras.is_empty() {
        return format!("no V4L2 camera is listed under {}", v4l_dir.display());
    }
    let listed: Vec<String> = cameras
        .iter()
        .map(|c| {
            format!(
                "{} (serial {}, port {})",
                c.node.display(),
                c.serial.as_deref().unwrap_or("none"),
                c.port.as_deref().unwrap_or("none")
            )
        })
        .collect();
    format!("cameras here: {}", listed.join("; "))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fake /dev: `video0`..`video3` as files, and udev-style relative links to them.
    fn fake_dev() -> tempfile::TempDir {
        let dev = tempfile::tempdir().unwrap();
        for n in 0..4 {
            std::fs::write(dev.path().join(format!("video{n}")), b"").unwrap();
        }
        let v4l = dev.path().join("v4l");
        std::fs::create_dir_all(v4l.join("by-id")).unwrap();
        std::fs::create_dir_all(v4l.join("by-path")).unwrap();
        let link = |kind: &str, name: &str, node: &str| {
            std::os::unix::fs::symlink(format!("../../{node}"), v4l.join(kind).join(name)).unwrap();
        };
        // Two Orbbec cameras with serials, each with its metadata node; a webcam without a serial.
        link("by-id", "usb-Orbbec_R__Orbbec_DaBai_AY3E5120024-video-index0", "video0");
        link("by-id", "usb-Orbbec_R__Orbbec_DaBai_AY3E5120024-video-index1", "video1");
        link("by-id", "usb-Orbbec_R__Orbbec_DaBai_AY3E5120031-video-index0", "video2");
        link("by-id", "usb-046d_HD_Pro_Webcam_C920-video-index0", "video3");
        link("by-path", "pci-0000:00:14.0-usb-0:1:1.0-video-index0", "video0");
        link("by-path", "pci-0000:00:14.0-usb-0:1:1.0-video-index1", "video1");
        link("by-path", "pci-0000:00:14.0-usb-0:2:1.0-video-index0", "video2");
        link("by-path", "pci-0000:00:14.0-usb-0:4:1.0-video-index0", "video3");
        // A link whose camera was unplugged (udev normally removes it; a stale one must not be chosen).
        link("by-path", "pci-0000:00:14.0-usb-0:9:1.0-video-index0", "video9");
        dev
    }

    fn node(dev: &tempfile::TempDir, n: u32) -> PathBuf {
        std::fs::canonicalize(dev.path().join(format!("video{n}"))).unwrap()
    }

    #[test]
    fn selectors_parse_and_print() {
        assert_eq!(DeviceSelector::parse("serial:AY3E5120024").unwrap(), DeviceSelector::Serial("AY3E5120024".into()));
        let port = DeviceSelector::parse("port:pci-0000:00:14.0-usb-0:2:1.0-video-index0").unwrap();
        assert_eq!(port, DeviceSelector::Port("pci-0000:00:14.0-usb-0:2:1.0".into()), "the suffix is optional");
        assert_eq!(port.to_string(), "port:pci-0000:00:14.0-usb-0:2:1.0");
        assert_eq!(DeviceSelector::parse(" /dev/video0 ").unwrap(), DeviceSelector::Path("/dev/video0".into()));
        assert!(DeviceSelector::parse("video0").unwrap_err().contains("neither"));
        assert!(DeviceSelector::parse("serial:").is_err());
        assert!(DeviceSelector::parse("serial:../x").is_err());
    }

    #[test]
    fn a_serial_finds_its_capture_node_not_the_metadata_node() {
        let dev = fake_dev();
        let v4l = dev.path().join("v4l");
        let r = resolve(&DeviceSelector::Serial("AY3E5120024".into()), &v4l).unwrap();
        assert_eq!(r.node, node(&dev, 0));
        assert!(r.via.ends_with("by-id/usb-Orbbec_R__Orbbec_DaBai_AY3E5120024-video-index0"));
        let r = resolve(&DeviceSelector::Serial("AY3E5120031".into()), &v4l).unwrap();
        assert_eq!(r.node, node(&dev, 2));
        // A serial is matched whole: a prefix or suffix of one is no match.
        let e = resolve(&DeviceSelector::Serial("5120024".into()), &v4l).unwrap_err();
        assert!(e.contains("no camera with serial 5120024") && e.contains("serial AY3E5120024"), "{e}");
    }

    #[test]
    fn a_port_finds_whatever_is_plugged_there() {
        let dev = fake_dev();
        let v4l = dev.path().join("v4l");
        let r = resolve(&DeviceSelector::Port("pci-0000:00:14.0-usb-0:4:1.0".into()), &v4l).unwrap();
        assert_eq!(r.node, node(&dev, 3));
        // The unplugged port's stale link and an unknown port both say what is there instead.
        for port in ["pci-0000:00:14.0-usb-0:9:1.0", "pci-0000:00:14.0-usb-0:7:1.0"] {
            let e = resolve(&DeviceSelector::Port(port.into()), &v4l).unwrap_err();
            assert!(e.contains("does not exist") && e.contains("port pci-0000:00:14.0-usb-0:2:1.0"), "{e}");
        }
        // A plain path resolves through its links too.
        let by_path = v4l.join("by-path/pci-0000:00:14.0-usb-0:1:1.0-video-index0");
        assert_eq!(resolve(&DeviceSelector::Path(by_path), &v4l).unwrap().node, node(&dev, 0));
    }

    #[test]
    fn the_listing_groups_the_names_of_each_node() {
        let dev = fake_dev();
        let cams = list_cameras(&dev.path().join("v4l"));
        assert_eq!(cams.len(), 3, "{cams:?}");
        assert_eq!(cams[0].node, node(&dev, 0));
        assert_eq!(cams[0].serial.as_deref(), Some("AY3E5120024"));
        assert_eq!(cams[0].port.as_deref(), Some("pci-0000:00:14.0-usb-0:1:1.0"));
        assert_eq!(cams[2].by_id.as_deref(), Some("usb-046d_HD_Pro_Webcam_C920-video-index0"));
        assert_eq!(cams[2].serial.as_deref(), Some("C920"), "no serial: the model's last word, as documented");
    }

    #[test]
    fn a_shared_serial_asks_for_the_port_and_no_cameras_says_so() {
        let dev = fake_dev();
        let v4l = dev.path().join("v4l");
        std::os::unix::fs::symlink("../../video3", v4l.join("by-id/usb-Cheap_Cam_0001-video-index0")).unwrap();
        std::os::unix::fs::symlink("../../video2", v4l.join("by-id/usb-Cheap_Cam2_0001-video-index0")).unwrap();
        let e = resolve(&DeviceSelector::Serial("0001".into()), &v4l).unwrap_err();
        assert!(e.contains("2 cameras have serial 0001") && e.contains("by port"), "{e}");
        let empty = tempfile::tempdir().unwrap();
        let e = resolve(&DeviceSelector::Serial("X".into()), empty.path()).unwrap_err();
        assert!(e.contains("no V4L2 camera is listed"), "{e}");
    }
}
