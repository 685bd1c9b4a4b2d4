//! The `--bus` argument (docs/ARCHITECTURE.md, "Processes"): which transport, and where.

use core::fmt;
use core::str::FromStr;

/// The default TCP port of socketcand, and of the hub.
pub const SOCKETCAND_DEFAULT_PORT: u16 = 29536;

/// Name of the in-process bus that a bare `mem` opens.
pub const DEFAULT_MEM_NAME: &str = "default";

/// A parsed `--bus` value.
///
/// | text | value |
/// |---|---|
/// | `vcan0`, `can0` (any bare interface name) | [`BusSpec::SocketCan`] |
/// | `socketcan:NAME` | [`BusSpec::SocketCan`] |
/// | `socketcand://HOST:PORT/CHANNEL` (`PORT` defaults to 29536, `[::1]` for IPv6) | [`BusSpec::Socketcand`] |
/// | `mem`, `mem:NAME` | [`BusSpec::Mem`] |
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum BusSpec {
    /// A Linux SocketCAN interface (`vcan0`, `can0`).
    SocketCan {
        /// Kernel interface name, 1..=15 bytes.
        interface: String,
    },
    /// A socketcand server (a socketcand daemon or the hub), rawmode.
    Socketcand {
        /// Host name or IP address (an IPv6 address without brackets).
        host: String,
        /// TCP port.
        port: u16,
        /// The channel (interface) to open on the server.
        channel: String,
    },
    /// An in-process bus, shared by every endpoint opened with the same name
    /// in this process.
    Mem {
        /// The bus name (`default` for a bare `mem`).
        name: String,
    },
}

/// Why a `--bus` value was refused. Its message names the value and lists
/// the accepted forms.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bad bus {input:?}: {kind}; expected vcan0, can0, socketcan:NAME, \
     socketcand://HOST:PORT/CHANNEL, mem or mem:NAME"
)]
pub struct SpecError {
    /// The text that was given.
    pub input: String,
    /// What is wrong with it.
    pub kind: SpecErrorKind,
}

/// What is wrong with a `--bus` value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SpecErrorKind {
    /// Nothing was given.
    #[error("empty")]
    Empty,
    /// A `scheme:` other than `socketcan:`, `socketcand://` or `mem:`.
    #[error("unknown scheme {0:?}")]
    UnknownScheme(String),
    /// Not a valid Linux interface name.
    #[error("interface name {0:?} must be 1..=15 characters without white space, '/', ':' or '#'")]
    BadInterface(String),
    /// `socketcand://` without `HOST`.
    #[error("socketcand address has no host")]
    MissingHost,
    /// A port that is not 1..=65535.
    #[error("port {0:?} is not 1..=65535")]
    BadPort(String),
    /// `socketcand://HOST:PORT` without `/CHANNEL`.
    #[error("socketcand address has no /CHANNEL")]
    MissingChannel,
    /// `mem:` with an empty or odd name.
    #[error("in-process bus name {0:?} must be non-empty without white space")]
    BadMemName(String),
}

impl FromStr for BusSpec {
    type Err = SpecError;

    fn from_str(input: &str) -> Result<BusSpec, SpecError> {
        let err = |kind| SpecError {
            input: input.to_owned(),
            kind,
        };
        let text = input.trim();
        if text.is_empty() {
            return Err(err(SpecErrorKind::Empty));
        }
        if let Some(rest) = text.strip_prefix("socketcand://") {
            return parse_socketcand(rest).map_err(err);
        }
        if text == "mem" {
            return Ok(BusSpec::Mem {
                name: DEFAULT_MEM_NAME.to_owned(),
            });
        }
        if let Some(name) = text.strip_prefix("mem:") {
            if name.is_empty() || name.chars().any(char::is_whitespace) {
                return Err(err(SpecErrorKind::BadMemName(name.to_owned())));
            }
            return Ok(BusSpec::Mem {
                name: name.to_owned(),
            });
        }
        let interface = match text.split_once(':') {
            Some(("socketcan", name)) => name,
            Some((scheme, _)) => return Err(err(SpecErrorKind::UnknownScheme(scheme.to_owned()))),
            None => text,
        };
        if !valid_interface(interface) {
            return Err(err(SpecErrorKind::BadInterface(interface.to_owned())));
        }
        Ok(BusSpec::SocketCan {
            interface: interface.to_owned(),
        })
    }
}

impl fmt::Display for BusSpec {
    /// The canonical spelling, which parses back to the same value.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusSpec::SocketCan { interface } => write!(f, "socketcan:{interface}"),
            BusSpec::Socketcand {
                host,
                port,
                channel,
            } if host.contains(':') => write!(f, "socketcand://[{host}]:{port}/{channel}"),
            BusSpec::Socketcand {
                host,
                port,
                channel,
            } => write!(f, "socketcand://{host}:{port}/{channel}"),
            BusSpec::Mem { name } => write!(f, "mem:{name}"),
        }
    }
}

/// A Linux interface name (IFNAMSIZ 16 with the NUL), also usable as a
/// socketcand channel and a candump interface field.
pub(crate) fn valid_interface(name: &str) -> bool {
    (1..=15).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_graphic() && !matches!(b, b'/' | b':' | b'#' | b'<' | b'>'))
}

fn parse_socketcand(rest: &str) -> Result<BusSpec, SpecErrorKind> {
    let (authority, channel) = rest.split_once('/').ok_or(SpecErrorKind::MissingChannel)?;
    if channel.is_empty() {
        return Err(SpecErrorKind::MissingChannel);
    }
    if !valid_interface(channel) {
        return Err(SpecErrorKind::BadInterface(channel.to_owned()));
    }
    let (host, port) = if let Some(v6) = authority.strip_prefix('[') {
        let (host, after) = v6.split_once(']').ok_or(SpecErrorKind::MissingHost)?;
        match after {
            "" => (host, None),
            p => (
                host,
                Some(
                    p.strip_prefix(':')
                        .ok_or_else(|| SpecErrorKind::BadPort(p.to_owned()))?,
                ),
            ),
        }
    } else {
        match authority.rsplit_once(':') {
            Some((host, port)) => (host, Some(port)),
            None => (authority, None),
        }
    };
    if host.is_empty() || host.chars().any(char::is_whitespace) {
        return Err(SpecErrorKind::MissingHost);
    }
    let port = match port {
        None => SOCKETCAND_DEFAULT_PORT,
        Some(p) => p
            .parse::<u16>()
            .ok()
            .filter(|p| *p != 0)
            .ok_or_else(|| SpecErrorKind::BadPort(p.to_owned()))?,
    };
    Ok(BusSpec::Socketcand {
        host: host.to_owned(),
        port,
        channel: channel.to_owned(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<BusSpec, SpecErrorKind> {
        s.parse::<BusSpec>().map_err(|e| e.kind)
    }

    #[test]
    fn accepted_forms() {
        let can = |i: &str| BusSpec::SocketCan {
            interface: i.into(),
        };
        assert_eq!(parse("vcan0"), Ok(can("vcan0")));
        assert_eq!(parse("can0"), Ok(can("can0")));
        assert_eq!(parse("socketcan:can1"), Ok(can("can1")));
        assert_eq!(
            parse("socketcand://127.0.0.1:29536/can0"),
            Ok(BusSpec::Socketcand {
                host: "127.0.0.1".into(),
                port: 29536,
                channel: "can0".into()
            })
        );
        assert_eq!(
            parse("socketcand://pi.local/vcan0"),
            Ok(BusSpec::Socketcand {
                host: "pi.local".into(),
                port: SOCKETCAND_DEFAULT_PORT,
                channel: "vcan0".into()
            })
        );
        assert_eq!(
            parse("socketcand://[::1]:4000/can0"),
            Ok(BusSpec::Socketcand {
                host: "::1".into(),
                port: 4000,
                channel: "can0".into()
            })
        );
        assert_eq!(
            parse("mem"),
            Ok(BusSpec::Mem {
                name: "default".into()
            })
        );
        assert_eq!(parse("mem:rig"), Ok(BusSpec::Mem { name: "rig".into() }));
    }

    #[test]
    fn display_parses_back() {
        for s in [
            "socketcan:vcan0",
            "socketcand://127.0.0.1:29536/can0",
            "socketcand://[::1]:4000/can0",
            "mem:default",
        ] {
            let spec: BusSpec = s.parse().unwrap();
            assert_eq!(spec.to_string(), s);
            assert_eq!(spec.to_string().parse::<BusSpec>().unwrap(), spec);
        }
    }

    #[test]
    fn refused_forms_say_why() {
        use SpecErrorKind::*;
        assert_eq!(parse(""), Err(Empty));
        assert_eq!(parse("tcp://x:1/can0"), Err(UnknownScheme("tcp".into())));
        assert_eq!(
            parse("socketcand:/x"),
            Err(UnknownScheme("socketcand".into()))
        );
        assert!(matches!(
            parse("averyveryverylongname"),
            Err(BadInterface(_))
        ));
        assert!(matches!(parse("socketcan:"), Err(BadInterface(_))));
        assert_eq!(parse("socketcand://127.0.0.1:29536"), Err(MissingChannel));
        assert_eq!(parse("socketcand://127.0.0.1:29536/"), Err(MissingChannel));
        assert_eq!(parse("socketcand://:29536/can0"), Err(MissingHost));
        assert_eq!(
            parse("socketcand://h:99999/can0"),
            Err(BadPort("99999".into()))
        );
        assert_eq!(parse("socketcand://h:0/can0"), Err(BadPort("0".into())));
        assert_eq!(parse("mem:"), Err(BadMemName(String::new())));
        let msg = "bogus:x".parse::<BusSpec>().unwrap_err().to_string();
        assert!(
            msg.contains("bogus:x") && msg.contains("socketcand://HOST:PORT/CHANNEL"),
            "{msg}"
        );
    }
}
