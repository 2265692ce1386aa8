//! Command-line pieces the HIL binaries share.

use std::net::SocketAddr;

use crate::processes::BusSpec;

/// Which bus to speak: a SocketCAN interface, or CAN over UDP.
#[derive(clap::Args, Debug)]
pub struct BusArgs {
    /// SocketCAN interface (vcan0 by default unless --udp-bind is given).
    #[arg(long)]
    pub iface: Option<String>,
    /// CAN over UDP instead: bind this address.
    #[arg(long, conflicts_with = "iface")]
    pub udp_bind: Option<SocketAddr>,
    /// CAN over UDP: the peer (default: whoever sends first).
    #[arg(long, requires = "udp_bind")]
    pub udp_peer: Option<SocketAddr>,
}

impl BusArgs {
    /// The bus these arguments name.
    pub fn spec(&self) -> BusSpec {
        match self.udp_bind {
            Some(bind) => BusSpec::Udp { bind, peer: self.udp_peer },
            None => BusSpec::SocketCan(self.iface.clone().unwrap_or_else(|| "vcan0".into())),
        }
    }
}

/// Prints the error and exits with failure, or exits with success.
pub fn finish<T>(program: &str, result: Result<T, crate::Error>) -> std::process::ExitCode {
    match result {
        Ok(_) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{program}: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
