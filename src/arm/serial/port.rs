//! Finding, checking and opening serial ports.

use std::path::Path;
use std::time::Duration;

use serialport::{ClearBuffer, SerialPort, SerialPortType, TTYPort};

use super::error::open_error;
use super::SerialArmError;

/// A serial port found on this machine.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PortInfo {
    pub name: String,
    /// What kind of port it is, e.g. `USB 2341:0043 Arduino Uno`.
    pub description: String,
}

/// The serial ports of this machine (`mimic ports`). Pseudo-terminals (the
/// simulator's) are not listed; pass their path directly.
pub fn list_ports() -> Result<Vec<PortInfo>, SerialArmError> {
    // serialport's sysfs scan panics if /sys/class/tty is missing (some
    // containers); there are no ports to list then.
    if cfg!(target_os = "linux") && !Path::new("/sys/class/tty").is_dir() {
        return Ok(Vec::new());
    }
    let ports = serialport::available_ports().map_err(|e| SerialArmError::List {
        reason: e.description,
    })?;
    let mut out: Vec<PortInfo> = ports
        .into_iter()
        .map(|p| {
            let description = match p.port_type {
                SerialPortType::UsbPort(u) => {
                    let mut d = format!("USB {:04x}:{:04x}", u.vid, u.pid);
                    for s in [u.manufacturer, u.product].into_iter().flatten() {
                        d.push(' ');
                        d.push_str(&s);
                    }
                    d
                }
                SerialPortType::PciPort => "PCI".into(),
                SerialPortType::BluetoothPort => "Bluetooth".into(),
                SerialPortType::Unknown => "serial".into(),
            };
            PortInfo {
                name: p.port_name,
                description,
            }
        })
        .collect();
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// Checks, without opening it (opening resets an Arduino), that `name`
/// exists and may be opened for reading and writing: what a command that
/// talks to the arm only after long work checks first.
pub fn check_port(name: &str) -> Result<(), SerialArmError> {
    use std::os::unix::ffi::OsStrExt;
    if !Path::new(name).exists() {
        return Err(SerialArmError::PortMissing { port: name.into() });
    }
    let c = std::ffi::CString::new(Path::new(name).as_os_str().as_bytes()).map_err(|_| {
        SerialArmError::Open {
            port: name.into(),
            reason: "the name has a NUL byte".into(),
        }
    })?;
    // SAFETY: access(2) only reads the NUL-terminated path for the call.
    if unsafe { libc::access(c.as_ptr(), libc::R_OK | libc::W_OK) } != 0 {
        return Err(SerialArmError::PermissionDenied { port: name.into() });
    }
    Ok(())
}

/// Opens the port raw, 8N1, exclusively (TIOCEXCL plus an advisory lock, so
/// a second mimic, or anything else that locks, is refused as busy).
pub(super) fn open_port(name: &str, baud: u32) -> Result<TTYPort, SerialArmError> {
    if !Path::new(name).exists() {
        return Err(SerialArmError::PortMissing { port: name.into() });
    }
    let port = serialport::new(name, baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::from_millis(10))
        .exclusive(true)
        .open_native()
        .map_err(|e| open_error(name, e))?;
    let io_err = |e: serialport::Error| SerialArmError::Io {
        port: name.into(),
        source: e.into(),
    };
    // Whatever arrived before we were listening (boot noise) is not ours.
    port.clear(ClearBuffer::Input).map_err(io_err)?;
    Ok(port)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn list_ports_does_not_fail() {
        // Machines without serial hardware simply have none.
        let ports = list_ports().unwrap();
        for p in ports {
            assert!(p.name.starts_with('/'), "{p:?}");
        }
    }
}
