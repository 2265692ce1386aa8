//! `peg`: the command line of the cell.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!(
        "peg: the main job is not built yet. `peg run` needs the simulated cell (sim-target), the \
         rt-controller loop and the scripted expert wired together (issues 3, 4 and 5)."
    );
    ExitCode::from(2)
}
