//! SDO abort codes, CiA 301 §7.2.4.3.17 Table 22.

use core::fmt;

macro_rules! abort_codes {
    ($($variant:ident = $code:literal, $text:literal;)*) => {
        /// An SDO abort code (CiA 301 §7.2.4.3.17). A peer's abort is data:
        /// it says why the peer refused, not that the bus failed.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum SdoAbort {
            $(
                #[doc = concat!(stringify!($code), ": ", $text, ".")]
                $variant,
            )*
            /// A code outside the CiA 301 table (manufacturer or profile specific).
            Other(u32),
        }

        impl SdoAbort {
            /// Every code of the CiA 301 table.
            pub const ALL: &'static [SdoAbort] = &[$(SdoAbort::$variant),*];

            /// The 32-bit abort code.
            pub const fn code(self) -> u32 {
                match self {
                    $(SdoAbort::$variant => $code,)*
                    SdoAbort::Other(c) => c,
                }
            }

            /// The abort with code `code`; unknown codes become [`SdoAbort::Other`].
            pub const fn from_code(code: u32) -> SdoAbort {
                match code {
                    $($code => SdoAbort::$variant,)*
                    c => SdoAbort::Other(c),
                }
            }

            /// The standard text of CiA 301 Table 22 (empty for `Other`).
            pub const fn text(self) -> &'static str {
                match self {
                    $(SdoAbort::$variant => $text,)*
                    SdoAbort::Other(_) => "",
                }
            }
        }
    };
}

abort_codes! {
    ToggleBitNotAlternated = 0x0503_0000, "Toggle bit not alternated";
    ProtocolTimedOut = 0x0504_0000, "SDO protocol timed out";
    CommandSpecifierInvalid = 0x0504_0001, "Client/server command specifier not valid or unknown";
    InvalidBlockSize = 0x0504_0002, "Invalid block size (block mode only)";
    InvalidSequenceNumber = 0x0504_0003, "Invalid sequence number (block mode only)";
    CrcError = 0x0504_0004, "CRC error (block mode only)";
    OutOfMemory = 0x0504_0005, "Out of memory";
    UnsupportedAccess = 0x0601_0000, "Unsupported access to an object";
    ReadWriteOnly = 0x0601_0001, "Attempt to read a write only object";
    WriteReadOnly = 0x0601_0002, "Attempt to write a read only object";
    ObjectDoesNotExist = 0x0602_0000, "Object does not exist in the object dictionary";
    NotMappable = 0x0604_0041, "Object cannot be mapped to the PDO";
    PdoLengthExceeded = 0x0604_0042, "The number and length of the objects to be mapped would exceed PDO length";
    ParameterIncompatibility = 0x0604_0043, "General parameter incompatibility reason";
    InternalIncompatibility = 0x0604_0047, "General internal incompatibility in the device";
    HardwareError = 0x0606_0000, "Access failed due to a hardware error";
    DataTypeLengthMismatch = 0x0607_0010, "Data type does not match, length of service parameter does not match";
    DataTypeLengthTooHigh = 0x0607_0012, "Data type does not match, length of service parameter too high";
    DataTypeLengthTooLow = 0x0607_0013, "Data type does not match, length of service parameter too low";
    SubIndexDoesNotExist = 0x0609_0011, "Sub-index does not exist";
    InvalidValue = 0x0609_0030, "Invalid value for parameter (download only)";
    ValueTooHigh = 0x0609_0031, "Value of parameter written too high (download only)";
    ValueTooLow = 0x0609_0032, "Value of parameter written too low (download only)";
    MaxLessThanMin = 0x0609_0036, "Maximum value is less than minimum value";
    ResourceNotAvailable = 0x060A_0023, "Resource not available: SDO connection";
    GeneralError = 0x0800_0000, "General error";
    CannotStore = 0x0800_0020, "Data cannot be transferred or stored to the application";
    LocalControl = 0x0800_0021, "Data cannot be transferred or stored to the application because of local control";
    DeviceState = 0x0800_0022, "Data cannot be transferred or stored to the application because of the present device state";
    NoObjectDictionary = 0x0800_0023, "Object dictionary dynamic generation fails or no object dictionary is present";
    NoDataAvailable = 0x0800_0024, "No data available";
}

impl SdoAbort {
    /// True for the refusals that mean "this object is not there" (CiA 301
    /// §7.2.4.3.17): 0x06020000 object does not exist, 0x06090011 sub-index
    /// does not exist.
    pub const fn is_absent(self) -> bool {
        matches!(
            self,
            SdoAbort::ObjectDoesNotExist | SdoAbort::SubIndexDoesNotExist
        )
    }
}

impl fmt::Display for SdoAbort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SdoAbort::Other(c) => write!(f, "SDO abort 0x{c:08X}"),
            known => write!(f, "SDO abort 0x{:08X}: {}", known.code(), known.text()),
        }
    }
}

impl std::error::Error for SdoAbort {}

impl From<u32> for SdoAbort {
    fn from(code: u32) -> SdoAbort {
        SdoAbort::from_code(code)
    }
}

impl From<SdoAbort> for u32 {
    fn from(a: SdoAbort) -> u32 {
        a.code()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn table_codes() {
        assert_eq!(SdoAbort::ToggleBitNotAlternated.code(), 0x0503_0000);
        assert_eq!(SdoAbort::ProtocolTimedOut.code(), 0x0504_0000);
        assert_eq!(SdoAbort::CommandSpecifierInvalid.code(), 0x0504_0001);
        assert_eq!(SdoAbort::ReadWriteOnly.code(), 0x0601_0001);
        assert_eq!(SdoAbort::WriteReadOnly.code(), 0x0601_0002);
        assert_eq!(SdoAbort::ObjectDoesNotExist.code(), 0x0602_0000);
        assert_eq!(SdoAbort::SubIndexDoesNotExist.code(), 0x0609_0011);
        assert!(SdoAbort::from_code(0x0602_0000).is_absent());
        assert!(SdoAbort::from_code(0x0609_0011).is_absent());
        assert!(!SdoAbort::from_code(0x0601_0002).is_absent());
        assert!(!SdoAbort::Other(0x0800_0000).is_absent());
        assert_eq!(SdoAbort::DeviceState.code(), 0x0800_0022);
        assert_eq!(SdoAbort::ALL.len(), 31);
        assert_eq!(SdoAbort::from_code(0x0800_0020), SdoAbort::CannotStore);
        assert_eq!(
            SdoAbort::from_code(0x1234_5678),
            SdoAbort::Other(0x1234_5678)
        );
        assert_eq!(
            SdoAbort::ObjectDoesNotExist.to_string(),
            "SDO abort 0x06020000: Object does not exist in the object dictionary"
        );
    }

    #[test]
    fn every_known_code_round_trips_and_has_text() {
        for &a in SdoAbort::ALL {
            assert_eq!(SdoAbort::from_code(a.code()), a);
            assert!(!a.text().is_empty());
        }
    }

    proptest! {
        #[test]
        fn from_code_code_is_identity(c in any::<u32>()) {
            prop_assert_eq!(SdoAbort::from_code(c).code(), c);
        }
    }
}
