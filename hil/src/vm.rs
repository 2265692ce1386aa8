//! The VM runner: where this kernel has no CAN (`CONFIG_CAN` unset), boot a stock Debian kernel
//! in qemu with an initramfs carrying busybox, the CAN modules and the HIL binaries, run
//! `hil-suite` inside, and read its verdicts from the serial console.
//!
//! - The modules load in the order can, can-raw, can-dev, vcan (vcan needs can-dev's symbols),
//!   then e1000 for the guest's network; `hil-suite` creates vcan0 over netlink.
//! - KVM is tried where `/dev/kvm` opens, but on nested virtualisation the guest can hang at
//!   boot, so without a sign of life in [`KVM_BOOT_DEADLINE`] the runner falls back to software
//!   emulation (TCG).
//! - Under TCG the guest runs the physics about a hundred times slower than the host, too slow
//!   for real time, so the robot (`hil-robot`) runs here on the host and `hil-bridge` puts its
//!   frames on the guest's vcan0 over qemu's user network (guest 10.0.2.15, host 10.0.2.2): the
//!   controller, the policy and the bus are the guest's.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use crate::Error;
use crate::suite::CaseResult;

/// How long a KVM guest gets to print its first line before the runner gives up on KVM.
pub const KVM_BOOT_DEADLINE: Duration = Duration::from_secs(20);

/// The modules the guest loads, in order, under `lib/modules/VERSION/kernel/`.
const MODULES: [&str; 5] = [
    "net/can/can.ko",
    "net/can/can-raw.ko",
    "drivers/net/can/dev/can-dev.ko",
    "drivers/net/can/vcan.ko",
    "drivers/net/ethernet/intel/e1000/e1000.ko",
];

/// The HIL binaries the guest runs.
const GUEST_BINARIES: [&str; 4] = ["hil-suite", "hil-controller", "hil-policy", "hil-bridge"];

/// Which accelerator qemu uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accel {
    /// KVM if it boots, else TCG.
    Auto,
    /// KVM only.
    Kvm,
    /// Software emulation only.
    Tcg,
}

/// How the VM runner runs.
#[derive(Debug, Clone)]
pub struct VmOptions {
    /// Directory of the HIL binaries (`hil-robot` and the guest's).
    pub bin_dir: PathBuf,
    /// Scratch directory: initramfs, the host robot's logs.
    pub work: PathBuf,
    /// Accelerator.
    pub accel: Accel,
    /// The whole run, boot to power-off.
    pub timeout: Duration,
    /// Run only the cases whose name contains this.
    pub only: Option<String>,
}

/// What came back from the guest.
#[derive(Debug, Clone)]
pub struct VmReport {
    /// "kvm" or "tcg".
    pub accel: &'static str,
    /// Seconds from qemu's start to the guest's first line.
    pub boot_seconds: f64,
    /// Every console line.
    pub console: Vec<String>,
    /// The suite's verdicts.
    pub cases: Vec<CaseResult>,
    /// `HIL-SUMMARY` as printed.
    pub summary: Option<String>,
    /// The suite's exit code inside the guest.
    pub exit_code: Option<i32>,
}

/// A kernel image with its modules directory.
#[derive(Debug, Clone)]
pub struct Kernel {
    /// `vmlinuz-VERSION`.
    pub image: PathBuf,
    /// `/lib/modules/VERSION`.
    pub modules: PathBuf,
}

/// The newest kernel under /boot whose modules include CAN.
pub fn find_kernel() -> Result<Kernel, Error> {
    let mut found: Vec<Kernel> = std::fs::read_dir("/boot")
        .map_err(|e| Error::Vm(format!("cannot read /boot: {e}")))?
        .filter_map(|entry| {
            let name = entry.ok()?.file_name().into_string().ok()?;
            let version = name.strip_prefix("vmlinuz-")?;
            let modules = Path::new("/lib/modules").join(version);
            MODULES
                .iter()
                .all(|m| modules.join("kernel").join(m).exists())
                .then(|| Kernel { image: Path::new("/boot").join(&name), modules })
        })
        .collect();
    found.sort_by(|a, b| a.image.cmp(&b.image));
    found.pop().ok_or_else(|| {
        Error::Vm(
            "no kernel under /boot with the can, can-raw, can-dev, vcan and e1000 modules; \
                   install linux-image-amd64 (scripts/install-test-deps does)"
                .into(),
        )
    })
}

fn which(program: &str) -> Result<PathBuf, Error> {
    std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|dir| dir.join(program))
        .find(|p| p.is_file())
        .ok_or_else(|| Error::Vm(format!("{program} not found; scripts/install-test-deps installs it")))
}

/// A minimal writer of the `newc` cpio format the kernel unpacks as its initramfs.
pub struct Cpio {
    out: Vec<u8>,
    inode: u32,
}

impl Default for Cpio {
    fn default() -> Self {
        Self::new()
    }
}

impl Cpio {
    /// An empty archive.
    pub fn new() -> Self {
        Self { out: Vec::new(), inode: 1 }
    }

    fn entry(&mut self, name: &str, mode: u32, rdev: (u32, u32), data: &[u8]) {
        let fields = [self.inode, mode, 0, 0, 1, 0, data.len() as u32, 0, 0, rdev.0, rdev.1, name.len() as u32 + 1, 0];
        self.inode += 1;
        self.out.extend_from_slice(b"070701");
        for f in fields {
            self.out.extend_from_slice(format!("{f:08X}").as_bytes());
        }
        self.out.extend_from_slice(name.as_bytes());
        self.out.push(0);
        self.pad();
        self.out.extend_from_slice(data);
        self.pad();
    }

    fn pad(&mut self) {
        while !self.out.len().is_multiple_of(4) {
            self.out.push(0);
        }
    }

    /// A directory.
    pub fn dir(&mut self, name: &str) {
        self.entry(name, 0o040755, (0, 0), &[]);
    }

    /// A regular file.
    pub fn file(&mut self, name: &str, executable: bool, data: &[u8]) {
        self.entry(name, if executable { 0o100755 } else { 0o100644 }, (0, 0), data);
    }

    /// A character device.
    pub fn char_device(&mut self, name: &str, major: u32, minor: u32) {
        self.entry(name, 0o020600, (major, minor), &[]);
    }

    /// The finished archive.
    pub fn finish(mut self) -> Vec<u8> {
        self.entry("TRAILER!!!", 0, (0, 0), &[]);
        self.out
    }
}

/// The shared libraries `binary` loads (with the loader), from ldd.
fn shared_libraries(binary: &Path) -> Result<Vec<PathBuf>, Error> {
    let out = Command::new("ldd").arg(binary).output().map_err(|e| Error::Vm(format!("ldd: {e}")))?;
    let text = String::from_utf8_lossy(&out.stdout);
    if text.contains("not a dynamic executable") || text.contains("statically linked") {
        return Ok(Vec::new());
    }
    Ok(text
        .lines()
        .filter_map(|l| l.split_whitespace().find(|w| w.starts_with('/')).map(PathBuf::from))
        .filter(|p| p.is_file())
        .collect())
}

/// The binary without its debug information (much smaller to unpack), or as it is.
fn stripped(binary: &Path, scratch: &Path) -> Result<Vec<u8>, Error> {
    let target = scratch.join(binary.file_name().unwrap_or_default());
    let ok = Command::new("strip")
        .arg("--strip-debug")
        .arg("-o")
        .arg(&target)
        .arg(binary)
        .status()
        .is_ok_and(|s| s.success());
    Ok(std::fs::read(if ok { &target } else { binary })?)
}

fn init_script(robot_port: u16, only: Option<&str>) -> String {
    let modules: Vec<String> = MODULES
        .iter()
        .map(|m| format!("/modules/{}", Path::new(m).file_name().unwrap_or_default().to_string_lossy()))
        .collect();
    let only = only.map(|o| format!(" --only {o}")).unwrap_or_default();
    format!(
        r#"#!/bin/busybox sh
B=/bin/busybox
$B mount -t proc proc /proc
$B mount -t sysfs sys /sys
$B mount -t devtmpfs dev /dev
$B mount -t tmpfs tmp /tmp
echo HIL-BOOT
for m in {modules}; do $B insmod $m || echo "HIL-ERROR insmod $m failed"; done
$B ip link set lo up
for i in 1 2 3 4 5 6 7 8 9 10; do [ -e /sys/class/net/eth0 ] && break; $B sleep 0.2; done
$B ip link set eth0 up
$B ip addr add 10.0.2.15/24 dev eth0
cd /tmp
/bin/hil-suite --iface vcan0 --robot-udp 10.0.2.2:{robot_port} --out /tmp/hil-out{only}
code=$?
echo "HIL-NET vcan0 rx_dropped $($B cat /sys/class/net/vcan0/statistics/rx_dropped) tx_dropped $($B cat /sys/class/net/vcan0/statistics/tx_dropped)"
$B cat /proc/net/softnet_stat | while read l; do echo "HIL-NET softnet $l"; done
$B cat /proc/net/can/stats | while read l; do echo "HIL-NET can $l"; done
echo "HIL-EXIT $code"
$B poweroff -f
"#,
        modules = modules.join(" "),
    )
}

/// Builds the initramfs for `kernel` into `work/initramfs.cpio`.
pub fn build_initramfs(options: &VmOptions, kernel: &Kernel, robot_port: u16) -> Result<PathBuf, Error> {
    let scratch = options.work.join("strip");
    std::fs::create_dir_all(&scratch)?;
    let mut cpio = Cpio::new();
    for d in ["bin", "dev", "proc", "sys", "tmp", "modules", "lib", "lib64", "usr", "usr/lib"] {
        cpio.dir(d);
    }
    cpio.char_device("dev/console", 5, 1);
    cpio.file("init", true, init_script(robot_port, options.only.as_deref()).as_bytes());
    cpio.file("bin/busybox", true, &std::fs::read(which("busybox")?)?);
    let mut libraries = std::collections::BTreeSet::new();
    for name in GUEST_BINARIES {
        let path = options.bin_dir.join(name);
        if !path.is_file() {
            return Err(Error::Vm(format!("{} is missing; build the hil binaries first", path.display())));
        }
        cpio.file(&format!("bin/{name}"), true, &stripped(&path, &scratch)?);
        libraries.extend(shared_libraries(&path)?);
    }
    let mut dirs = std::collections::BTreeSet::new();
    for lib in &libraries {
        let inside = lib.strip_prefix("/").unwrap_or(lib);
        let parents: Vec<_> = inside.ancestors().skip(1).collect();
        // Outermost first: the kernel makes a file's directory only if it came before it.
        for parent in parents.into_iter().rev() {
            let p = parent.to_string_lossy().into_owned();
            if !p.is_empty() && !["lib", "lib64", "usr", "usr/lib"].contains(&p.as_str()) && dirs.insert(p.clone()) {
                cpio.dir(&p);
            }
        }
        cpio.file(&inside.to_string_lossy(), true, &std::fs::read(lib)?);
    }
    for m in MODULES {
        let name = Path::new(m).file_name().unwrap_or_default().to_string_lossy();
        cpio.file(&format!("modules/{name}"), false, &std::fs::read(kernel.modules.join("kernel").join(m))?);
    }
    let path = options.work.join("initramfs.cpio");
    std::fs::write(&path, cpio.finish())?;
    Ok(path)
}

fn kvm_usable() -> bool {
    std::fs::OpenOptions::new().read(true).write(true).open("/dev/kvm").is_ok()
}

/// qemu with its console lines arriving on a channel.
struct Guest {
    child: Child,
    lines: Receiver<String>,
    started: Instant,
}

impl Guest {
    fn boot(qemu: &Path, kernel: &Kernel, initramfs: &Path, kvm: bool) -> Result<Self, Error> {
        let mut command = Command::new(qemu);
        if kvm {
            command.args(["-accel", "kvm", "-cpu", "host"]);
        } else {
            command.args(["-accel", "tcg,thread=multi", "-cpu", "max"]);
        }
        command
            .args(["-smp", "2", "-m", "1024", "-display", "none", "-monitor", "none", "-serial", "stdio"])
            .args(["-no-reboot", "-nic", "user,model=e1000"])
            .arg("-kernel")
            .arg(&kernel.image)
            .arg("-initrd")
            .arg(initramfs)
            // The kernel hands unknown `KEY=value` arguments to init as its environment.
            .args([
                "-append",
                if kvm { "console=ttyS0 quiet panic=-1" } else { "console=ttyS0 quiet panic=-1 HIL_EMULATED=1" },
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        ahead_of_the_host(&mut command);
        let mut child = command.spawn().map_err(|e| Error::Vm(format!("cannot start qemu: {e}")))?;
        let stdout = child.stdout.take().ok_or_else(|| Error::Vm("qemu has no stdout".into()))?;
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).split(b'\n') {
                let Ok(bytes) = line else { break };
                // The firmware's escape sequences and carriage returns are noise here.
                let text: String = String::from_utf8_lossy(&bytes).chars().filter(|c| !c.is_control()).collect();
                if tx.send(text).is_err() {
                    break;
                }
            }
        });
        Ok(Self { child, lines, started: Instant::now() })
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Guest {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Where allowed, runs `command` ahead of this machine's other work (nice -10). The guest's
/// vCPU threads and the host-side robot share the machine's cores with whatever else runs here;
/// both are the robot cell's real time, and the robot, idle most of the tick, must not wait
/// behind the emulator to answer a SYNC either, so both get it.
fn ahead_of_the_host(command: &mut Command) {
    // Safety: setpriority(2) only, between fork and exec.
    unsafe {
        command.pre_exec(|| {
            libc::setpriority(libc::PRIO_PROCESS, 0, -10);
            Ok(())
        });
    }
}

/// The robot process on the host, listening on UDP.
fn start_robot(options: &VmOptions) -> Result<(Child, u16), Error> {
    let log = std::fs::File::create(options.work.join("robot.err"))?;
    let mut command = Command::new(options.bin_dir.join("hil-robot"));
    ahead_of_the_host(&mut command);
    let mut child = command
        .args(["--udp-bind", "127.0.0.1:0"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .map_err(|e| Error::Vm(format!("cannot start hil-robot: {e}")))?;
    let mut line = String::new();
    if let Some(out) = child.stdout.take() {
        BufReader::new(out).read_line(&mut line)?;
    }
    let port = line
        .trim()
        .strip_prefix("listening ")
        .and_then(|a| a.parse::<std::net::SocketAddr>().ok())
        .map(|a| a.port())
        .ok_or_else(|| Error::Vm(format!("hil-robot did not start (said {line:?})")))?;
    Ok((child, port))
}

fn parse_case(line: &str) -> Option<CaseResult> {
    let rest = line.strip_prefix("HIL-CASE ")?;
    let mut parts = rest.splitn(3, ' ');
    let name = parts.next()?.to_string();
    let passed = parts.next()? == "PASS";
    Some(CaseResult { name, passed, detail: parts.next().unwrap_or("").to_string() })
}

/// Boots the guest, runs the suite in it, and collects its verdicts. Console lines are echoed
/// to stderr as they come.
pub fn run(options: &VmOptions) -> Result<VmReport, Error> {
    std::fs::create_dir_all(&options.work)?;
    let kernel = find_kernel()?;
    let qemu = which("qemu-system-x86_64")?;
    let (mut robot, port) = start_robot(options)?;
    let result = (|| {
        let initramfs = build_initramfs(options, &kernel, port)?;
        let try_kvm = match options.accel {
            Accel::Auto => kvm_usable(),
            Accel::Kvm => true,
            Accel::Tcg => false,
        };
        let mut attempts = if try_kvm { vec![true] } else { vec![] };
        if options.accel != Accel::Kvm {
            attempts.push(false);
        }
        for kvm in attempts {
            let accel = if kvm { "kvm" } else { "tcg" };
            eprintln!("vm: booting {} with {accel}", kernel.image.display());
            let mut guest = Guest::boot(&qemu, &kernel, &initramfs, kvm)?;
            let first_line_by = if kvm && options.accel == Accel::Auto { Some(KVM_BOOT_DEADLINE) } else { None };
            match collect(&mut guest, options.timeout, first_line_by, accel)? {
                Some(report) => return Ok(report),
                None => eprintln!("vm: no sign of life with {accel} in {KVM_BOOT_DEADLINE:?}; trying the next"),
            }
        }
        Err(Error::Vm("the guest did not boot".into()))
    })();
    // Safety: kill(2) on our own child.
    unsafe { libc::kill(robot.id() as libc::pid_t, libc::SIGTERM) };
    let _ = robot.wait();
    // Its closing line says whether the host side kept up (physics lag, SYNC timeouts).
    if let Ok(said) = std::fs::read_to_string(options.work.join("robot.err"))
        && let Some(last) = said.lines().last()
    {
        eprintln!("vm: host robot: {last}");
    }
    result
}

/// Reads the console until the suite's exit line (or the timeout). `None`: the guest said
/// nothing by `first_line_by`.
fn collect(
    guest: &mut Guest,
    timeout: Duration,
    first_line_by: Option<Duration>,
    accel: &'static str,
) -> Result<Option<VmReport>, Error> {
    let mut report =
        VmReport { accel, boot_seconds: 0.0, console: Vec::new(), cases: Vec::new(), summary: None, exit_code: None };
    let deadline = guest.started + timeout;
    let mut booted = false;
    let stderr = std::io::stderr();
    loop {
        let wait = match (booted, first_line_by) {
            (false, Some(d)) => (guest.started + d).saturating_duration_since(Instant::now()),
            _ => deadline.saturating_duration_since(Instant::now()),
        };
        let line = match guest.lines.recv_timeout(wait) {
            Ok(line) => line,
            Err(RecvTimeoutError::Timeout) if !booted && first_line_by.is_some() => {
                guest.kill();
                return Ok(None);
            }
            Err(RecvTimeoutError::Timeout) => {
                guest.kill();
                return Err(Error::Vm(format!(
                    "the guest did not finish in {timeout:?}; last lines: {:?}",
                    tail(&report)
                )));
            }
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let _ = writeln!(stderr.lock(), "vm| {line}");
        if !booted && line.contains("HIL-BOOT") {
            booted = true;
            report.boot_seconds = guest.started.elapsed().as_secs_f64();
        }
        if let Some(case) = parse_case(&line) {
            report.cases.push(case);
        } else if let Some(summary) = line.strip_prefix("HIL-SUMMARY ") {
            report.summary = Some(summary.to_string());
        } else if let Some(code) = line.strip_prefix("HIL-EXIT ") {
            report.exit_code = code.trim().parse().ok();
        }
        report.console.push(line);
    }
    let _ = guest.child.wait();
    if !booted {
        return Err(Error::Vm(format!("the guest never booted; console: {:?}", tail(&report))));
    }
    Ok(Some(report))
}

fn tail(report: &VmReport) -> &[String] {
    &report.console[report.console.len().saturating_sub(10)..]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpio_entries_follow_newc() {
        let mut cpio = Cpio::new();
        cpio.file("init", true, b"#!/bin/sh\n");
        let bytes = cpio.finish();
        assert_eq!(&bytes[..6], b"070701");
        assert_eq!(bytes.len() % 4, 0);
        // Header: 6 + 13 * 8 bytes; the name "init\0" then padding to 4; the 10 data bytes.
        let header = 6 + 13 * 8;
        assert_eq!(&bytes[header..header + 5], b"init\0");
        let mode = u32::from_str_radix(std::str::from_utf8(&bytes[14..22]).unwrap(), 16).unwrap();
        assert_eq!(mode, 0o100755);
        let size = u32::from_str_radix(std::str::from_utf8(&bytes[54..62]).unwrap(), 16).unwrap();
        assert_eq!(size, 10);
        let data_at = (header + 5).next_multiple_of(4);
        assert_eq!(&bytes[data_at..data_at + 10], b"#!/bin/sh\n");
        assert!(bytes.windows(10).any(|w| w == b"TRAILER!!!"));
    }

    #[test]
    fn console_verdicts_parse() {
        let case = parse_case("HIL-CASE drop-all PASS held 0 tick(s)").unwrap();
        assert_eq!(case, CaseResult { name: "drop-all".into(), passed: true, detail: "held 0 tick(s)".into() });
        assert!(!parse_case("HIL-CASE flood FAIL nope").unwrap().passed);
        assert_eq!(parse_case("something else"), None);
    }
}
