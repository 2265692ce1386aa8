//! Our candump logs are read by the can-utils tools (`log2long`, `log2asc`), frame for frame.

use std::io::Write;
use std::process::{Command, Stdio};

use hil::candump::{CandumpWriter, Tapped, read_log};
use protocol::bus::{CanBus, InProcessBus, Side};
use protocol::can::{Frame, RawFrame};
use sim_target::nodes::CellNodes;
use sim_target::{Cell, CellConfig};

/// One tick of real traffic: the controller's SYNC and the nodes' answers, logged by the tap.
fn logged_tick() -> (Vec<RawFrame>, Vec<u8>) {
    let mut nodes = CellNodes::new(Cell::new(CellConfig::default()).unwrap());
    let mut bus = InProcessBus::<64>::new();
    let sync = Frame::Sync { tick: 20 }.encode().unwrap();
    let mut controller = Tapped::new(bus.endpoint(Side::Controller), CandumpWriter::new(Vec::new(), "vcan0"));
    controller.send(&sync).unwrap();
    let (_, log) = controller.finish().unwrap();
    nodes.process(&mut bus.endpoint(Side::Robot)).unwrap();
    let mut frames = vec![sync];
    let mut controller = Tapped::new(bus.endpoint(Side::Controller), CandumpWriter::new(log, "vcan0"));
    while let Some(f) = controller.try_recv().unwrap() {
        frames.push(f);
    }
    let (_, log) = controller.finish().unwrap();
    (frames, log)
}

fn tool(name: &str, args: &[&str], input: &[u8]) -> String {
    let mut child = Command::new(name)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{name} is not installed ({e}); run scripts/install-test-deps"));
    child.stdin.take().unwrap().write_all(input).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{name} failed");
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn can_utils_read_our_logs_frame_for_frame() {
    let (frames, log) = logged_tick();
    assert!(frames.len() > 20, "a tick carries SYNC, state frames and heartbeats");
    assert_eq!(read_log(log.as_slice()).unwrap().iter().map(|l| l.frame).collect::<Vec<_>>(), frames);

    // log2long: "(ts)  vcan0  181   [8]  A0 86 01 ..."
    let long = tool("log2long", &[], &log);
    let parsed: Vec<RawFrame> = long
        .lines()
        .map(|line| {
            let words: Vec<&str> = line.split_whitespace().collect();
            let id = u16::from_str_radix(words[2], 16).unwrap();
            let len: usize = words[3].trim_matches(|c| c == '[' || c == ']').parse().unwrap();
            let data: Vec<u8> = words[4..4 + len].iter().map(|b| u8::from_str_radix(b, 16).unwrap()).collect();
            RawFrame::new(id, &data).unwrap()
        })
        .collect();
    assert_eq!(parsed, frames);

    // log2asc turns every frame into one ASC line.
    let asc = tool("log2asc", &["vcan0"], &log);
    let frame_lines = asc.lines().filter(|l| l.contains(" Rx ")).count();
    assert_eq!(frame_lines, frames.len(), "{asc}");
}
