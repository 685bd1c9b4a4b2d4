//! CiA 402 drive profile: device control (CiA 402-2 §6.3 / IEC 61800-7-201
//! §6.3 "power drive system finite state automaton", PDS FSA).
//!
//! What it is for:
//! - the controlword 0x6040 and its device-control commands (CiA 402-2 Table
//!   "Command coding"), encoded and decoded;
//! - the statusword 0x6041 and its decoding into the power state with the
//!   standard masks 0x004F / 0x006F, and its encoding from a state plus the
//!   other bits;
//! - the drive-side state machine as a pure transition function covering
//!   transitions 0–16;
//! - the master-side helper that picks the next controlword on the way to
//!   Operation enabled (or to a quick stop, or to disabled);
//! - modes of operation 0x6060 / 0x6061, supported drive modes 0x6502, homing
//!   methods 0x6098.
//!
//! What it guarantees: every function is total (no panics on any 16-bit word),
//! and the transition function never skips more than one transition per call
//! — a drive evaluates it once per cycle, as real drives do.
//!
//! What it does not do: the motion itself. The actions returned with a
//! transition (switch the power stage on, enable the drive function, start the
//! quick-stop ramp, …) are carried out by the owner.
//!
//! Simplification of the quick stop option code 0x605A (CiA 402-2 §6.5.3):
//! the nine codes collapse into three behaviours, [`QuickStopOption`]:
//! code 0 disables the drive function at once (transition 12 on the next
//! evaluation, whether or not the motor has stopped), codes 1–4 stop and then
//! pass to Switch on disabled (transition 12 once the owner reports the motion
//! stopped), codes 5–8 stop and stay in Quick stop active (leave by
//! transition 16 with Enable operation, or 12 with Disable voltage). The
//! deceleration (ramp, quick-stop ramp, current limit, voltage limit) that
//! distinguishes codes inside a group is the owner's choice.

use core::fmt;

/// The controlword, object 0x6040 (CiA 402-2 §6.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Controlword(pub u16);

impl Controlword {
    /// Bit 0: switch on.
    pub const SWITCH_ON: u16 = 0x0001;
    /// Bit 1: enable voltage.
    pub const ENABLE_VOLTAGE: u16 = 0x0002;
    /// Bit 2: quick stop (active low: 0 requests a quick stop).
    pub const QUICK_STOP: u16 = 0x0004;
    /// Bit 3: enable operation.
    pub const ENABLE_OPERATION: u16 = 0x0008;
    /// Bits 4–6: operation-mode specific (bit 4 in homing mode: homing
    /// operation start; in profile position: new set-point).
    pub const MODE_SPECIFIC_4_6: u16 = 0x0070;
    /// Bit 4 in homing mode: start homing.
    pub const HOMING_START: u16 = 0x0010;
    /// Bit 7: fault reset, acting on its rising edge.
    pub const FAULT_RESET: u16 = 0x0080;
    /// Bit 8: halt.
    pub const HALT: u16 = 0x0100;
    /// Bit 9: operation-mode specific.
    pub const MODE_SPECIFIC_9: u16 = 0x0200;
    /// Bits 11–15: manufacturer specific.
    pub const MANUFACTURER: u16 = 0xF800;
    /// The bits that code the device-control command: 0–3 and 7.
    pub const COMMAND_MASK: u16 = 0x008F;

    /// True when every bit of `bits` is set.
    pub const fn has(self, bits: u16) -> bool {
        self.0 & bits == bits
    }

    /// This controlword with the command bits (0–3, 7) replaced by those of
    /// `command`; every other bit kept.
    pub const fn with_command(self, command: Command) -> Controlword {
        Controlword((self.0 & !Self::COMMAND_MASK) | command.bits())
    }

    /// The command this controlword gives, given the one before it (for the
    /// fault-reset edge). See [`Command::decode`].
    pub const fn command(self, previous: Controlword) -> Command {
        Command::decode(self, previous)
    }
}

impl fmt::Display for Controlword {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:04X}", self.0)
    }
}

/// A device-control command (CiA 402-2 §6.3.1, command coding over bits 7,
/// 3, 2, 1, 0; `x` = irrelevant):
///
/// | command | bits 7 3 2 1 0 | canonical word | transitions |
/// |---|---|---|---|
/// | Shutdown | 0 x 1 1 0 | 0x0006 | 2, 6, 8 |
/// | Switch on | 0 0 1 1 1 | 0x0007 | 3 |
/// | Disable voltage | 0 x x 0 x | 0x0000 | 7, 9, 10, 12 |
/// | Quick stop | 0 x 0 1 x | 0x0002 | 7, 10, 11 |
/// | Disable operation | 0 0 1 1 1 | 0x0007 | 5 |
/// | Enable operation | 0 1 1 1 1 | 0x000F | 4, 16 (and 3 + 4) |
/// | Fault reset | 0→1 x x x x | 0x0080 | 15 |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// Shutdown.
    Shutdown,
    /// Switch on (the same bits as Disable operation; the state tells which).
    SwitchOn,
    /// Disable voltage.
    DisableVoltage,
    /// Quick stop.
    QuickStop,
    /// Disable operation (the same bits as Switch on).
    DisableOperation,
    /// Enable operation (also "switch on + enable operation" from Ready to
    /// switch on).
    EnableOperation,
    /// Fault reset: the rising edge of bit 7.
    FaultReset,
}

impl Command {
    /// Every command.
    pub const ALL: [Command; 7] = [
        Command::Shutdown,
        Command::SwitchOn,
        Command::DisableVoltage,
        Command::QuickStop,
        Command::DisableOperation,
        Command::EnableOperation,
        Command::FaultReset,
    ];

    /// The canonical command bits (0–3, 7) of this command.
    pub const fn bits(self) -> u16 {
        match self {
            Command::Shutdown => 0x0006,
            Command::SwitchOn | Command::DisableOperation => 0x0007,
            Command::DisableVoltage => 0x0000,
            Command::QuickStop => 0x0002,
            Command::EnableOperation => 0x000F,
            Command::FaultReset => 0x0080,
        }
    }

    /// The canonical controlword of this command (other bits 0).
    pub const fn controlword(self) -> Controlword {
        Controlword(self.bits())
    }

    /// Decode the command of `cw`, given the controlword before it.
    ///
    /// A rising edge of bit 7 is Fault reset whatever the other bits say.
    /// Otherwise bits 0–3 decide, in the priority of the command table:
    /// bit 1 clear is Disable voltage, then bit 2 clear is Quick stop, then
    /// bit 0 clear is Shutdown, then bit 3 clear is Switch on (= Disable
    /// operation, reported as [`Command::SwitchOn`]), else Enable operation.
    /// A bit 7 held high (no edge) is ignored.
    pub const fn decode(cw: Controlword, previous: Controlword) -> Command {
        let rising =
            cw.0 & Controlword::FAULT_RESET != 0 && previous.0 & Controlword::FAULT_RESET == 0;
        if rising {
            Command::FaultReset
        } else if cw.0 & Controlword::ENABLE_VOLTAGE == 0 {
            Command::DisableVoltage
        } else if cw.0 & Controlword::QUICK_STOP == 0 {
            Command::QuickStop
        } else if cw.0 & Controlword::SWITCH_ON == 0 {
            Command::Shutdown
        } else if cw.0 & Controlword::ENABLE_OPERATION == 0 {
            Command::SwitchOn
        } else {
            Command::EnableOperation
        }
    }
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Command::Shutdown => "shutdown",
            Command::SwitchOn => "switch on",
            Command::DisableVoltage => "disable voltage",
            Command::QuickStop => "quick stop",
            Command::DisableOperation => "disable operation",
            Command::EnableOperation => "enable operation",
            Command::FaultReset => "fault reset",
        })
    }
}

/// A state of the power drive system state machine (CiA 402-2 §6.3.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PowerState {
    /// Not ready to switch on: initialising, self-test; brake applied.
    NotReadyToSwitchOn,
    /// Switch on disabled: initialised, no high voltage required.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on: high voltage applied, drive function disabled.
    SwitchedOn,
    /// Operation enabled: the drive follows its set-points.
    OperationEnabled,
    /// Quick stop active: the quick stop function is executing (or done, for
    /// option codes 5–8).
    QuickStopActive,
    /// Fault reaction active: the configured fault reaction is executing.
    FaultReactionActive,
    /// Fault: drive function disabled until a fault reset.
    Fault,
}

impl PowerState {
    /// Every state.
    pub const ALL: [PowerState; 8] = [
        PowerState::NotReadyToSwitchOn,
        PowerState::SwitchOnDisabled,
        PowerState::ReadyToSwitchOn,
        PowerState::SwitchedOn,
        PowerState::OperationEnabled,
        PowerState::QuickStopActive,
        PowerState::FaultReactionActive,
        PowerState::Fault,
    ];

    /// The state's statusword pattern: `(mask, value)` with
    /// `statusword & mask == value` (CiA 402-2 Table "State coding").
    pub const fn pattern(self) -> (u16, u16) {
        match self {
            PowerState::NotReadyToSwitchOn => (0x004F, 0x0000),
            PowerState::SwitchOnDisabled => (0x004F, 0x0040),
            PowerState::ReadyToSwitchOn => (0x006F, 0x0021),
            PowerState::SwitchedOn => (0x006F, 0x0023),
            PowerState::OperationEnabled => (0x006F, 0x0027),
            PowerState::QuickStopActive => (0x006F, 0x0007),
            PowerState::FaultReactionActive => (0x004F, 0x000F),
            PowerState::Fault => (0x004F, 0x0008),
        }
    }

    /// True in the states where the drive function is enabled (torque may be
    /// applied): Operation enabled, Quick stop active, Fault reaction active.
    pub const fn drive_function_enabled(self) -> bool {
        matches!(
            self,
            PowerState::OperationEnabled
                | PowerState::QuickStopActive
                | PowerState::FaultReactionActive
        )
    }
}

impl fmt::Display for PowerState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            PowerState::NotReadyToSwitchOn => "not ready to switch on",
            PowerState::SwitchOnDisabled => "switch on disabled",
            PowerState::ReadyToSwitchOn => "ready to switch on",
            PowerState::SwitchedOn => "switched on",
            PowerState::OperationEnabled => "operation enabled",
            PowerState::QuickStopActive => "quick stop active",
            PowerState::FaultReactionActive => "fault reaction active",
            PowerState::Fault => "fault",
        })
    }
}

/// The statusword, object 0x6041 (CiA 402-2 §6.3.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Statusword(pub u16);

impl Statusword {
    /// Bit 0: ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 0x0001;
    /// Bit 1: switched on.
    pub const SWITCHED_ON: u16 = 0x0002;
    /// Bit 2: operation enabled.
    pub const OPERATION_ENABLED: u16 = 0x0004;
    /// Bit 3: fault.
    pub const FAULT: u16 = 0x0008;
    /// Bit 4: voltage enabled (high voltage applied).
    pub const VOLTAGE_ENABLED: u16 = 0x0010;
    /// Bit 5: quick stop (active low: 0 while a quick stop is active).
    pub const QUICK_STOP: u16 = 0x0020;
    /// Bit 6: switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 0x0040;
    /// Bit 7: warning.
    pub const WARNING: u16 = 0x0080;
    /// Bit 8: manufacturer specific.
    pub const MANUFACTURER_8: u16 = 0x0100;
    /// Bit 9: remote (the controlword is processed).
    pub const REMOTE: u16 = 0x0200;
    /// Bit 10: target reached (operation-mode dependent meaning).
    pub const TARGET_REACHED: u16 = 0x0400;
    /// Bit 11: internal limit active.
    pub const INTERNAL_LIMIT_ACTIVE: u16 = 0x0800;
    /// Bit 12: operation-mode specific (homing: homing attained; cyclic
    /// synchronous modes: drive follows the command value).
    pub const MODE_SPECIFIC_12: u16 = 0x1000;
    /// Bit 13: operation-mode specific (homing: homing error; CSP: following
    /// error).
    pub const MODE_SPECIFIC_13: u16 = 0x2000;
    /// Bits 14–15: manufacturer specific.
    pub const MANUFACTURER_14_15: u16 = 0xC000;
    /// Bit 12 in homing mode: homing attained.
    pub const HOMING_ATTAINED: u16 = Self::MODE_SPECIFIC_12;
    /// Bit 13 in homing mode: homing error.
    pub const HOMING_ERROR: u16 = Self::MODE_SPECIFIC_13;
    /// Bit 12 in CSP/CSV/CST: the drive follows the command value.
    pub const FOLLOWS_COMMAND_VALUE: u16 = Self::MODE_SPECIFIC_12;
    /// Bit 13 in CSP: following error.
    pub const FOLLOWING_ERROR: u16 = Self::MODE_SPECIFIC_13;
    /// The bits that code the state: 0–3, 5, 6.
    pub const STATE_MASK: u16 = 0x006F;

    /// The statusword of `state` with the other bits from `flags`.
    pub const fn encode(state: PowerState, flags: StatusFlags) -> Statusword {
        Statusword(state.pattern().1 | flags.bits())
    }

    /// The power state, or `None` for a bit pattern no state has (for
    /// example 0x0001 with bit 5 clear).
    pub const fn power_state(self) -> Option<PowerState> {
        let mut i = 0;
        while i < PowerState::ALL.len() {
            let s = PowerState::ALL[i];
            let (mask, value) = s.pattern();
            if self.0 & mask == value {
                return Some(s);
            }
            i += 1;
        }
        None
    }

    /// The bits other than the state bits.
    pub const fn flags(self) -> StatusFlags {
        StatusFlags::from_bits(self.0)
    }

    /// True when every bit of `bits` is set.
    pub const fn has(self, bits: u16) -> bool {
        self.0 & bits == bits
    }
}

impl fmt::Display for Statusword {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.power_state() {
            Some(s) => write!(f, "0x{:04X} ({s})", self.0),
            None => write!(f, "0x{:04X} (no state)", self.0),
        }
    }
}

/// The statusword bits that are not the state: voltage enabled, warning,
/// remote, target reached, internal limit active, the mode-specific bits 12
/// and 13, and the manufacturer bits 8, 14, 15.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct StatusFlags {
    /// Bit 4.
    pub voltage_enabled: bool,
    /// Bit 7.
    pub warning: bool,
    /// Bit 9.
    pub remote: bool,
    /// Bit 10.
    pub target_reached: bool,
    /// Bit 11.
    pub internal_limit_active: bool,
    /// Bit 12.
    pub mode_bit_12: bool,
    /// Bit 13.
    pub mode_bit_13: bool,
    /// Bits 8, 14, 15 as they sit in the statusword (other bits ignored).
    pub manufacturer: u16,
}

impl StatusFlags {
    const MANUFACTURER_MASK: u16 = Statusword::MANUFACTURER_8 | Statusword::MANUFACTURER_14_15;

    /// The flags as statusword bits.
    pub const fn bits(self) -> u16 {
        let mut b = self.manufacturer & Self::MANUFACTURER_MASK;
        if self.voltage_enabled {
            b |= Statusword::VOLTAGE_ENABLED;
        }
        if self.warning {
            b |= Statusword::WARNING;
        }
        if self.remote {
            b |= Statusword::REMOTE;
        }
        if self.target_reached {
            b |= Statusword::TARGET_REACHED;
        }
        if self.internal_limit_active {
            b |= Statusword::INTERNAL_LIMIT_ACTIVE;
        }
        if self.mode_bit_12 {
            b |= Statusword::MODE_SPECIFIC_12;
        }
        if self.mode_bit_13 {
            b |= Statusword::MODE_SPECIFIC_13;
        }
        b
    }

    /// The flags of a statusword (state bits ignored).
    pub const fn from_bits(sw: u16) -> StatusFlags {
        StatusFlags {
            voltage_enabled: sw & Statusword::VOLTAGE_ENABLED != 0,
            warning: sw & Statusword::WARNING != 0,
            remote: sw & Statusword::REMOTE != 0,
            target_reached: sw & Statusword::TARGET_REACHED != 0,
            internal_limit_active: sw & Statusword::INTERNAL_LIMIT_ACTIVE != 0,
            mode_bit_12: sw & Statusword::MODE_SPECIFIC_12 != 0,
            mode_bit_13: sw & Statusword::MODE_SPECIFIC_13 != 0,
            manufacturer: sw & Self::MANUFACTURER_MASK,
        }
    }
}

/// A numbered transition of the state machine (CiA 402-2 Figure "PDS FSA"),
/// 0..=16.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TransitionId(pub u8);

impl fmt::Display for TransitionId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "transition {}", self.0)
    }
}

/// What the drive must do on a transition (CiA 402-2 Table "Transition
/// events and actions").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Action {
    /// Switch the high-power supply on (transition 3).
    SwitchOnPower,
    /// Switch the high-power supply off (6, 8, 9, 10, 12, 14).
    SwitchOffPower,
    /// Enable the drive function and clear internal set-points (4, 16).
    EnableDriveFunction,
    /// Disable the drive function; an unbraked motor turns freely (5, 8, 9,
    /// 12, 14).
    DisableDriveFunction,
    /// Start the quick stop function (11).
    StartQuickStop,
    /// Execute the configured fault reaction (13).
    StartFaultReaction,
    /// Reset the fault condition (15).
    ResetFault,
}

/// The result of one evaluation of the state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    /// The state after the evaluation.
    pub state: PowerState,
    /// The transition taken, if any.
    pub transition: Option<TransitionId>,
    /// What the drive must do for it, in order.
    pub actions: &'static [Action],
}

/// The quick stop option code 0x605A, simplified to three behaviours (see the
/// module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum QuickStopOption {
    /// Code 0: disable the drive function at once; to Switch on disabled.
    DisableDrive,
    /// Codes 1–4 (and manufacturer-specific negative codes): stop, then to
    /// Switch on disabled. Code 2 (quick-stop ramp) is CiA 402's default.
    #[default]
    StopThenDisable,
    /// Codes 5–8: stop and stay in Quick stop active.
    StopAndStay,
}

impl QuickStopOption {
    /// The behaviour of 0x605A = `code`.
    pub const fn from_code(code: i16) -> QuickStopOption {
        match code {
            0 => QuickStopOption::DisableDrive,
            5..=8 => QuickStopOption::StopAndStay,
            _ => QuickStopOption::StopThenDisable,
        }
    }
}

/// The inputs of one evaluation of the drive-side state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveInputs {
    /// The controlword now.
    pub controlword: Controlword,
    /// The controlword at the previous evaluation (for the fault-reset edge).
    pub previous: Controlword,
    /// An internal fault is present.
    pub fault: bool,
    /// The motion has come to rest: the quick stop or the fault reaction in
    /// progress is complete.
    pub motion_stopped: bool,
}

/// One evaluation of the drive-side state machine, simplified: the quick
/// stop and the fault reaction complete by the next evaluation after they
/// start, and the quick stop option is CiA 402's default (code 2, stop then
/// Switch on disabled). See [`transition_with`] for the full form.
pub fn transition(
    state: PowerState,
    controlword: Controlword,
    previous: Controlword,
    fault: bool,
) -> Step {
    let inputs = DriveInputs {
        controlword,
        previous,
        fault,
        motion_stopped: true,
    };
    transition_with(state, &inputs, QuickStopOption::default())
}

/// One evaluation of the drive-side state machine (CiA 402-2 §6.3.2,
/// transitions 1–16; transition 0, power-on, is the initial state
/// [`PowerState::NotReadyToSwitchOn`]).
///
/// At most one transition is taken per call: "switch on + enable operation"
/// (0x000F) from Ready to switch on takes 3 now and 4 at the next call.
/// An internal fault takes transition 13 from every state except Fault
/// reaction active and Fault; transition 1 (initialisation done) is taken at
/// the first call without a fault; a fault reset (rising edge of bit 7) in
/// Fault takes 15 only when no fault is present any more.
pub fn transition_with(state: PowerState, inputs: &DriveInputs, option: QuickStopOption) -> Step {
    use Action::*;
    use PowerState::*;

    const NONE: &[Action] = &[];
    let go = |to: PowerState, n: u8, actions: &'static [Action]| Step {
        state: to,
        transition: Some(TransitionId(n)),
        actions,
    };
    let stay = Step {
        state,
        transition: None,
        actions: NONE,
    };

    if inputs.fault && !matches!(state, FaultReactionActive | Fault) {
        return go(FaultReactionActive, 13, &[StartFaultReaction]);
    }
    let command = Command::decode(inputs.controlword, inputs.previous);
    match state {
        NotReadyToSwitchOn => go(SwitchOnDisabled, 1, NONE),
        SwitchOnDisabled => match command {
            Command::Shutdown => go(ReadyToSwitchOn, 2, NONE),
            _ => stay,
        },
        ReadyToSwitchOn => match command {
            Command::SwitchOn | Command::DisableOperation | Command::EnableOperation => {
                go(SwitchedOn, 3, &[SwitchOnPower])
            }
            Command::DisableVoltage | Command::QuickStop => go(SwitchOnDisabled, 7, NONE),
            Command::Shutdown | Command::FaultReset => stay,
        },
        SwitchedOn => match command {
            Command::EnableOperation => go(OperationEnabled, 4, &[EnableDriveFunction]),
            Command::Shutdown => go(ReadyToSwitchOn, 6, &[SwitchOffPower]),
            Command::DisableVoltage | Command::QuickStop => {
                go(SwitchOnDisabled, 10, &[SwitchOffPower])
            }
            Command::SwitchOn | Command::DisableOperation | Command::FaultReset => stay,
        },
        OperationEnabled => match command {
            Command::SwitchOn | Command::DisableOperation => {
                go(SwitchedOn, 5, &[DisableDriveFunction])
            }
            Command::Shutdown => go(ReadyToSwitchOn, 8, &[DisableDriveFunction, SwitchOffPower]),
            Command::DisableVoltage => {
                go(SwitchOnDisabled, 9, &[DisableDriveFunction, SwitchOffPower])
            }
            Command::QuickStop => go(QuickStopActive, 11, &[StartQuickStop]),
            Command::EnableOperation | Command::FaultReset => stay,
        },
        QuickStopActive => {
            let to_disabled = go(
                SwitchOnDisabled,
                12,
                &[DisableDriveFunction, SwitchOffPower],
            );
            if command == Command::DisableVoltage {
                return to_disabled;
            }
            match option {
                QuickStopOption::DisableDrive => to_disabled,
                QuickStopOption::StopThenDisable if inputs.motion_stopped => to_disabled,
                QuickStopOption::StopThenDisable => stay,
                QuickStopOption::StopAndStay if command == Command::EnableOperation => {
                    go(OperationEnabled, 16, &[EnableDriveFunction])
                }
                QuickStopOption::StopAndStay => stay,
            }
        }
        FaultReactionActive if inputs.motion_stopped => {
            go(Fault, 14, &[DisableDriveFunction, SwitchOffPower])
        }
        FaultReactionActive => stay,
        Fault if command == Command::FaultReset && !inputs.fault => {
            go(SwitchOnDisabled, 15, &[ResetFault])
        }
        Fault => stay,
    }
}

/// Where the master wants a drive to go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Target {
    /// Operation enabled, resetting a fault on the way.
    OperationEnabled,
    /// Quick stop: Quick stop active from Operation enabled, Switch on
    /// disabled from the other states. Never resets a fault.
    QuickStop,
    /// Switch on disabled (Disable voltage). Never resets a fault.
    Disabled,
}

/// The master's next controlword to walk a drive in `state` toward `target`,
/// one transition per call: the command bits (0–3, 7) are set, every other
/// bit of `previous` (halt, mode-specific, manufacturer bits) is kept.
///
/// Toward Operation enabled: Not ready to switch on and Fault reaction
/// active wait (Disable voltage); Switch on disabled → Shutdown; Ready to
/// switch on → Switch on; Switched on and Operation enabled → Enable
/// operation; Quick stop active → Disable voltage (transition 12, valid for
/// every option code) and then the normal walk; Fault → Fault reset, which
/// first clears bit 7 when `previous` already had it set, so that the drive
/// sees a rising edge.
pub fn next_controlword(state: PowerState, target: Target, previous: Controlword) -> Controlword {
    let command = match target {
        Target::OperationEnabled => match state {
            PowerState::NotReadyToSwitchOn
            | PowerState::FaultReactionActive
            | PowerState::QuickStopActive => Command::DisableVoltage,
            PowerState::SwitchOnDisabled => Command::Shutdown,
            PowerState::ReadyToSwitchOn => Command::SwitchOn,
            PowerState::SwitchedOn | PowerState::OperationEnabled => Command::EnableOperation,
            PowerState::Fault if previous.has(Controlword::FAULT_RESET) => Command::DisableVoltage,
            PowerState::Fault => Command::FaultReset,
        },
        Target::QuickStop => Command::QuickStop,
        Target::Disabled => Command::DisableVoltage,
    };
    previous.with_command(command)
}

/// Modes of operation, objects 0x6060 (requested) and 0x6061 (displayed),
/// INTEGER8 (CiA 402-2 §6.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModeOfOperation {
    /// 0: no mode assigned / no mode change.
    NoMode,
    /// 1: profile position (pp).
    ProfilePosition,
    /// 2: velocity (vl).
    Velocity,
    /// 3: profile velocity (pv).
    ProfileVelocity,
    /// 4: profile torque (tq).
    ProfileTorque,
    /// 6: homing (hm).
    Homing,
    /// 7: interpolated position (ip).
    InterpolatedPosition,
    /// 8: cyclic synchronous position (csp).
    CyclicSynchronousPosition,
    /// 9: cyclic synchronous velocity (csv).
    CyclicSynchronousVelocity,
    /// 10: cyclic synchronous torque (cst). The gateway's mode.
    CyclicSynchronousTorque,
    /// 11: cyclic synchronous torque with commutation angle (cstca).
    CyclicSynchronousTorqueCommutation,
    /// Any other value: reserved (5, 12..=127) or manufacturer specific
    /// (-128..=-1). Never holds a value that has a variant of its own.
    Other(i8),
}

impl ModeOfOperation {
    /// The mode of 0x6060 / 0x6061 value `raw`.
    pub const fn from_i8(raw: i8) -> ModeOfOperation {
        match raw {
            0 => ModeOfOperation::NoMode,
            1 => ModeOfOperation::ProfilePosition,
            2 => ModeOfOperation::Velocity,
            3 => ModeOfOperation::ProfileVelocity,
            4 => ModeOfOperation::ProfileTorque,
            6 => ModeOfOperation::Homing,
            7 => ModeOfOperation::InterpolatedPosition,
            8 => ModeOfOperation::CyclicSynchronousPosition,
            9 => ModeOfOperation::CyclicSynchronousVelocity,
            10 => ModeOfOperation::CyclicSynchronousTorque,
            11 => ModeOfOperation::CyclicSynchronousTorqueCommutation,
            other => ModeOfOperation::Other(other),
        }
    }

    /// The 0x6060 / 0x6061 value.
    pub const fn to_i8(self) -> i8 {
        match self {
            ModeOfOperation::NoMode => 0,
            ModeOfOperation::ProfilePosition => 1,
            ModeOfOperation::Velocity => 2,
            ModeOfOperation::ProfileVelocity => 3,
            ModeOfOperation::ProfileTorque => 4,
            ModeOfOperation::Homing => 6,
            ModeOfOperation::InterpolatedPosition => 7,
            ModeOfOperation::CyclicSynchronousPosition => 8,
            ModeOfOperation::CyclicSynchronousVelocity => 9,
            ModeOfOperation::CyclicSynchronousTorque => 10,
            ModeOfOperation::CyclicSynchronousTorqueCommutation => 11,
            ModeOfOperation::Other(raw) => raw,
        }
    }

    /// The mode's bit in 0x6502 *Supported drive modes*, for the standard
    /// modes.
    pub const fn supported_bit(self) -> Option<u32> {
        match self {
            ModeOfOperation::ProfilePosition => Some(SupportedDriveModes::PP),
            ModeOfOperation::Velocity => Some(SupportedDriveModes::VL),
            ModeOfOperation::ProfileVelocity => Some(SupportedDriveModes::PV),
            ModeOfOperation::ProfileTorque => Some(SupportedDriveModes::TQ),
            ModeOfOperation::Homing => Some(SupportedDriveModes::HM),
            ModeOfOperation::InterpolatedPosition => Some(SupportedDriveModes::IP),
            ModeOfOperation::CyclicSynchronousPosition => Some(SupportedDriveModes::CSP),
            ModeOfOperation::CyclicSynchronousVelocity => Some(SupportedDriveModes::CSV),
            ModeOfOperation::CyclicSynchronousTorque => Some(SupportedDriveModes::CST),
            ModeOfOperation::CyclicSynchronousTorqueCommutation => Some(SupportedDriveModes::CSTCA),
            ModeOfOperation::NoMode | ModeOfOperation::Other(_) => None,
        }
    }
}

impl From<i8> for ModeOfOperation {
    fn from(raw: i8) -> ModeOfOperation {
        ModeOfOperation::from_i8(raw)
    }
}

impl From<ModeOfOperation> for i8 {
    fn from(mode: ModeOfOperation) -> i8 {
        mode.to_i8()
    }
}

impl fmt::Display for ModeOfOperation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = match self {
            ModeOfOperation::NoMode => "no mode",
            ModeOfOperation::ProfilePosition => "profile position",
            ModeOfOperation::Velocity => "velocity",
            ModeOfOperation::ProfileVelocity => "profile velocity",
            ModeOfOperation::ProfileTorque => "profile torque",
            ModeOfOperation::Homing => "homing",
            ModeOfOperation::InterpolatedPosition => "interpolated position",
            ModeOfOperation::CyclicSynchronousPosition => "cyclic synchronous position",
            ModeOfOperation::CyclicSynchronousVelocity => "cyclic synchronous velocity",
            ModeOfOperation::CyclicSynchronousTorque => "cyclic synchronous torque",
            ModeOfOperation::CyclicSynchronousTorqueCommutation => {
                "cyclic synchronous torque with commutation angle"
            }
            ModeOfOperation::Other(raw) if *raw < 0 => return write!(f, "manufacturer mode {raw}"),
            ModeOfOperation::Other(raw) => return write!(f, "reserved mode {raw}"),
        };
        f.write_str(name)
    }
}

/// Object 0x6502 *Supported drive modes*, UNSIGNED32 (CiA 402-2 §6.4): one
/// bit per mode; bits 16–31 manufacturer specific.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct SupportedDriveModes(pub u32);

impl SupportedDriveModes {
    /// Bit 0: profile position.
    pub const PP: u32 = 1 << 0;
    /// Bit 1: velocity.
    pub const VL: u32 = 1 << 1;
    /// Bit 2: profile velocity.
    pub const PV: u32 = 1 << 2;
    /// Bit 3: profile torque.
    pub const TQ: u32 = 1 << 3;
    /// Bit 5: homing (bit 4 is reserved).
    pub const HM: u32 = 1 << 5;
    /// Bit 6: interpolated position.
    pub const IP: u32 = 1 << 6;
    /// Bit 7: cyclic synchronous position.
    pub const CSP: u32 = 1 << 7;
    /// Bit 8: cyclic synchronous velocity.
    pub const CSV: u32 = 1 << 8;
    /// Bit 9: cyclic synchronous torque.
    pub const CST: u32 = 1 << 9;
    /// Bit 10: cyclic synchronous torque with commutation angle.
    pub const CSTCA: u32 = 1 << 10;

    /// The value listing `modes` (modes without a bit are ignored).
    pub fn from_modes(modes: &[ModeOfOperation]) -> SupportedDriveModes {
        SupportedDriveModes(
            modes
                .iter()
                .filter_map(|m| m.supported_bit())
                .fold(0, |a, b| a | b),
        )
    }

    /// True when `mode` is supported.
    pub const fn supports(self, mode: ModeOfOperation) -> bool {
        match mode.supported_bit() {
            Some(bit) => self.0 & bit != 0,
            None => false,
        }
    }
}

/// Homing methods, object 0x6098 *Homing method*, INTEGER8 (CiA 402-2 §6.7,
/// IEC 61800-7-201 "Homing mode"). "Negative"/"positive" is the direction of
/// travel toward the reference; methods 17–30 are 1–14 without the index
/// pulse; -128..=-1 are manufacturer specific; 0 is no homing.
pub mod homing_method {
    /// 0: no homing operation.
    pub const NONE: i8 = 0;
    /// 1: negative limit switch, then the index pulse.
    pub const NEGATIVE_LIMIT_AND_INDEX: i8 = 1;
    /// 2: positive limit switch, then the index pulse.
    pub const POSITIVE_LIMIT_AND_INDEX: i8 = 2;
    /// 3: positive home switch (edge on its negative side), then the index pulse.
    pub const POSITIVE_HOME_SWITCH_AND_INDEX_3: i8 = 3;
    /// 4: positive home switch (edge on its positive side), then the index pulse.
    pub const POSITIVE_HOME_SWITCH_AND_INDEX_4: i8 = 4;
    /// 5: negative home switch (edge on its positive side), then the index pulse.
    pub const NEGATIVE_HOME_SWITCH_AND_INDEX_5: i8 = 5;
    /// 6: negative home switch (edge on its negative side), then the index pulse.
    pub const NEGATIVE_HOME_SWITCH_AND_INDEX_6: i8 = 6;
    /// 7..=10: home switch and index pulse, reversing at the positive limit switch.
    pub const HOME_SWITCH_INDEX_POSITIVE_LIMIT: core::ops::RangeInclusive<i8> = 7..=10;
    /// 11..=14: home switch and index pulse, reversing at the negative limit switch.
    pub const HOME_SWITCH_INDEX_NEGATIVE_LIMIT: core::ops::RangeInclusive<i8> = 11..=14;
    /// 17: negative limit switch, no index pulse.
    pub const NEGATIVE_LIMIT: i8 = 17;
    /// 18: positive limit switch, no index pulse.
    pub const POSITIVE_LIMIT: i8 = 18;
    /// 19..=22: home switch edge, no index pulse (as 3..=6).
    pub const HOME_SWITCH: core::ops::RangeInclusive<i8> = 19..=22;
    /// 23..=30: home switch with limit-switch reversal, no index pulse (as 7..=14).
    pub const HOME_SWITCH_WITH_LIMIT: core::ops::RangeInclusive<i8> = 23..=30;
    /// 33: the next index pulse in the negative direction.
    pub const INDEX_NEGATIVE: i8 = 33;
    /// 34: the next index pulse in the positive direction.
    pub const INDEX_POSITIVE: i8 = 34;
    /// 35: the current position is home (older numbering, superseded by 37).
    pub const CURRENT_POSITION_OBSOLETE: i8 = 35;
    /// 37: the current position is home.
    pub const CURRENT_POSITION: i8 = 37;

    /// True for a method CiA 402 defines (1..=14, 17..=30, 33..=35, 37).
    pub const fn is_standard(method: i8) -> bool {
        matches!(method, 1..=14 | 17..=30 | 33..=35 | 37)
    }

    /// True for a manufacturer-specific method (-128..=-1).
    pub const fn is_manufacturer_specific(method: i8) -> bool {
        method < 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cw(raw: u16) -> Controlword {
        Controlword(raw)
    }

    /// Run the simplified state machine from `state` with a sequence of
    /// controlwords, returning the states and transitions.
    fn run(mut state: PowerState, words: &[u16]) -> (PowerState, Vec<u8>) {
        let mut prev = cw(0);
        let mut taken = Vec::new();
        for &w in words {
            let step = transition(state, cw(w), prev, false);
            if let Some(t) = step.transition {
                taken.push(t.0);
            }
            state = step.state;
            prev = cw(w);
        }
        (state, taken)
    }

    #[test]
    fn command_coding() {
        let none = cw(0);
        assert_eq!(Command::decode(cw(0x0006), none), Command::Shutdown);
        assert_eq!(
            Command::decode(cw(0x000E), none),
            Command::Shutdown,
            "bit 3 is x"
        );
        assert_eq!(Command::decode(cw(0x0007), none), Command::SwitchOn);
        assert_eq!(Command::decode(cw(0x000F), none), Command::EnableOperation);
        assert_eq!(Command::decode(cw(0x0000), none), Command::DisableVoltage);
        assert_eq!(
            Command::decode(cw(0x000D), none),
            Command::DisableVoltage,
            "bit 1 clear"
        );
        assert_eq!(Command::decode(cw(0x0002), none), Command::QuickStop);
        assert_eq!(Command::decode(cw(0x000B), none), Command::QuickStop);
        assert_eq!(Command::decode(cw(0x0080), none), Command::FaultReset);
        assert_eq!(Command::decode(cw(0x008F), none), Command::FaultReset);
        // Bit 7 held high: no edge, the other bits decide.
        assert_eq!(Command::decode(cw(0x0086), cw(0x0080)), Command::Shutdown);
        // Halt and mode bits do not change the command.
        assert_eq!(Command::decode(cw(0x011F), none), Command::EnableOperation);
        for c in Command::ALL {
            let expect = if c == Command::DisableOperation {
                Command::SwitchOn
            } else {
                c
            };
            assert_eq!(Command::decode(c.controlword(), none), expect);
        }
    }

    #[test]
    fn with_command_keeps_other_bits() {
        let w = cw(0x0110 | 0x000F); // halt + homing start + enable operation
        assert_eq!(w.with_command(Command::QuickStop), cw(0x0112));
        assert_eq!(w.with_command(Command::FaultReset), cw(0x0190));
    }

    #[test]
    fn statusword_fixtures() {
        // Typical words of real drives.
        let cases = [
            (0x0000, PowerState::NotReadyToSwitchOn),
            (0x0250, PowerState::SwitchOnDisabled), // bit 9 remote, bit 6, bit 4
            (0x0231, PowerState::ReadyToSwitchOn),  // bit 9, bit 5, bit 4, bit 0
            (0x0233, PowerState::SwitchedOn),
            (0x1637, PowerState::OperationEnabled), // + bit 12, 10 target reached
            (0x0217, PowerState::QuickStopActive),  // bit 5 clear
            (0x021F, PowerState::FaultReactionActive),
            (0x0218, PowerState::Fault),
            (0x0238, PowerState::Fault), // bit 5 is x in Fault
        ];
        for (raw, state) in cases {
            assert_eq!(Statusword(raw).power_state(), Some(state), "0x{raw:04X}");
        }
        // Ready to switch on needs bit 5.
        assert_eq!(Statusword(0x0001).power_state(), None);
        assert_eq!(
            Statusword(0x0250).to_string(),
            "0x0250 (switch on disabled)"
        );
    }

    #[test]
    fn statusword_encoding() {
        let flags = StatusFlags {
            voltage_enabled: true,
            remote: true,
            target_reached: true,
            ..Default::default()
        };
        // 0x0637 = remote | target reached | quick stop | voltage | op enabled | switched on | ready
        assert_eq!(
            Statusword::encode(PowerState::OperationEnabled, flags),
            Statusword(0x0637)
        );
        assert_eq!(
            Statusword::encode(PowerState::Fault, StatusFlags::default()),
            Statusword(0x0008)
        );
        let sw = Statusword::encode(PowerState::QuickStopActive, flags);
        assert!(!sw.has(Statusword::QUICK_STOP));
        assert_eq!(sw.flags(), flags);
    }

    #[test]
    fn walk_to_operation_enabled() {
        // 1, 2, 3, 4.
        let (s, t) = run(
            PowerState::NotReadyToSwitchOn,
            &[0x0000, 0x0006, 0x0007, 0x000F],
        );
        assert_eq!(s, PowerState::OperationEnabled);
        assert_eq!(t, [1, 2, 3, 4]);
        // Switch on + enable operation from Ready to switch on: 3 then 4.
        let (s, t) = run(PowerState::ReadyToSwitchOn, &[0x000F, 0x000F]);
        assert_eq!(s, PowerState::OperationEnabled);
        assert_eq!(t, [3, 4]);
    }

    #[test]
    fn every_transition_back() {
        use PowerState::*;
        let (s, t) = run(OperationEnabled, &[0x0007]);
        assert_eq!((s, t), (SwitchedOn, vec![5]));
        let (s, t) = run(SwitchedOn, &[0x0006]);
        assert_eq!((s, t), (ReadyToSwitchOn, vec![6]));
        let (s, t) = run(ReadyToSwitchOn, &[0x0000]);
        assert_eq!((s, t), (SwitchOnDisabled, vec![7]));
        let (s, t) = run(ReadyToSwitchOn, &[0x0002]);
        assert_eq!((s, t), (SwitchOnDisabled, vec![7]));
        let (s, t) = run(OperationEnabled, &[0x0006]);
        assert_eq!((s, t), (ReadyToSwitchOn, vec![8]));
        let (s, t) = run(OperationEnabled, &[0x0000]);
        assert_eq!((s, t), (SwitchOnDisabled, vec![9]));
        let (s, t) = run(SwitchedOn, &[0x0002]);
        assert_eq!((s, t), (SwitchOnDisabled, vec![10]));
        let (s, t) = run(SwitchedOn, &[0x0000]);
        assert_eq!((s, t), (SwitchOnDisabled, vec![10]));
        // 11 then 12 when the stop completes (default option, simplified form).
        let (s, t) = run(OperationEnabled, &[0x000B, 0x000B]);
        assert_eq!((s, t), (SwitchOnDisabled, vec![11, 12]));
    }

    #[test]
    fn transition_actions() {
        let step = transition(PowerState::ReadyToSwitchOn, cw(0x0007), cw(0x0006), false);
        assert_eq!(step.actions, [Action::SwitchOnPower]);
        let step = transition(PowerState::OperationEnabled, cw(0x0000), cw(0x000F), false);
        assert_eq!(
            step.actions,
            [Action::DisableDriveFunction, Action::SwitchOffPower]
        );
        let step = transition(PowerState::OperationEnabled, cw(0x000F), cw(0x000F), false);
        assert_eq!(step.transition, None);
        assert!(step.actions.is_empty());
    }

    #[test]
    fn quick_stop_options() {
        use PowerState::*;
        let moving = |c: u16, p: u16| DriveInputs {
            controlword: cw(c),
            previous: cw(p),
            fault: false,
            motion_stopped: false,
        };
        let stopped = |c: u16, p: u16| DriveInputs {
            motion_stopped: true,
            ..moving(c, p)
        };
        // Stop then disable: stays while moving, 12 when stopped.
        let o = QuickStopOption::from_code(2);
        assert_eq!(
            transition_with(QuickStopActive, &moving(0x0B, 0x0B), o).state,
            QuickStopActive
        );
        assert_eq!(
            transition_with(QuickStopActive, &stopped(0x0B, 0x0B), o).transition,
            Some(TransitionId(12))
        );
        // Disable voltage always takes 12.
        assert_eq!(
            transition_with(QuickStopActive, &moving(0x00, 0x0B), o).state,
            SwitchOnDisabled
        );
        // Code 0: at once.
        let o = QuickStopOption::from_code(0);
        assert_eq!(
            transition_with(QuickStopActive, &moving(0x0B, 0x0B), o).state,
            SwitchOnDisabled
        );
        // Codes 5..=8: stay, and 16 back with enable operation.
        let o = QuickStopOption::from_code(6);
        assert_eq!(
            transition_with(QuickStopActive, &stopped(0x0B, 0x0B), o).state,
            QuickStopActive
        );
        let back = transition_with(QuickStopActive, &stopped(0x0F, 0x0B), o);
        assert_eq!(back.transition, Some(TransitionId(16)));
        assert_eq!(back.state, OperationEnabled);
        assert_eq!(back.actions, [Action::EnableDriveFunction]);
    }

    #[test]
    fn fault_reaction_and_reset() {
        use PowerState::*;
        // 13 from any state but the fault ones.
        for s in PowerState::ALL {
            let step = transition(s, cw(0x000F), cw(0x000F), true);
            if matches!(s, FaultReactionActive | Fault) {
                assert_ne!(step.transition, Some(TransitionId(13)));
            } else {
                assert_eq!(step.transition, Some(TransitionId(13)), "{s}");
                assert_eq!(step.actions, [Action::StartFaultReaction]);
            }
        }
        // Reaction not complete: stays.
        let busy = DriveInputs {
            controlword: cw(0x0F),
            previous: cw(0x0F),
            fault: true,
            motion_stopped: false,
        };
        assert_eq!(
            transition_with(FaultReactionActive, &busy, QuickStopOption::default()).state,
            FaultReactionActive
        );
        // 14 once complete.
        assert_eq!(
            transition(FaultReactionActive, cw(0x0F), cw(0x0F), true).transition,
            Some(TransitionId(14))
        );
        // Reset while the fault is present: nothing.
        assert_eq!(transition(Fault, cw(0x80), cw(0x00), true).state, Fault);
        // Level without edge: nothing.
        assert_eq!(transition(Fault, cw(0x80), cw(0x80), false).state, Fault);
        // Edge, fault gone: 15.
        let step = transition(Fault, cw(0x80), cw(0x00), false);
        assert_eq!(
            (step.state, step.transition),
            (SwitchOnDisabled, Some(TransitionId(15)))
        );
        assert_eq!(step.actions, [Action::ResetFault]);
    }

    #[test]
    fn master_walks_from_fault_to_operation_enabled() {
        let mut state = PowerState::Fault;
        let mut prev = cw(0x0080); // bit 7 already high: must fall first
        let mut words = Vec::new();
        for _ in 0..10 {
            let next = next_controlword(state, Target::OperationEnabled, prev);
            words.push(next.0);
            state = transition(state, next, prev, false).state;
            prev = next;
            if state == PowerState::OperationEnabled {
                break;
            }
        }
        assert_eq!(state, PowerState::OperationEnabled);
        assert_eq!(words, [0x0000, 0x0080, 0x0006, 0x0007, 0x000F]);
    }

    #[test]
    fn master_quick_stop_and_disable() {
        let prev = cw(0x010F);
        assert_eq!(
            next_controlword(PowerState::OperationEnabled, Target::QuickStop, prev),
            cw(0x0102)
        );
        assert_eq!(
            next_controlword(PowerState::OperationEnabled, Target::Disabled, prev),
            cw(0x0100)
        );
        assert_eq!(
            next_controlword(PowerState::Fault, Target::Disabled, cw(0)),
            cw(0),
            "no reset"
        );
        assert_eq!(
            next_controlword(
                PowerState::QuickStopActive,
                Target::OperationEnabled,
                cw(0x02)
            ),
            cw(0x00)
        );
    }

    #[test]
    fn modes_and_supported_modes() {
        assert_eq!(
            ModeOfOperation::from_i8(10),
            ModeOfOperation::CyclicSynchronousTorque
        );
        assert_eq!(ModeOfOperation::from_i8(6), ModeOfOperation::Homing);
        assert_eq!(ModeOfOperation::from_i8(5), ModeOfOperation::Other(5));
        assert_eq!(
            ModeOfOperation::from_i8(-3).to_string(),
            "manufacturer mode -3"
        );
        let s = SupportedDriveModes::from_modes(&[
            ModeOfOperation::Homing,
            ModeOfOperation::CyclicSynchronousPosition,
            ModeOfOperation::CyclicSynchronousTorque,
        ]);
        // bit 5 (hm) | bit 7 (csp) | bit 9 (cst)
        assert_eq!(s, SupportedDriveModes(0x0000_02A0));
        assert!(s.supports(ModeOfOperation::Homing));
        assert!(!s.supports(ModeOfOperation::ProfileVelocity));
        assert!(!s.supports(ModeOfOperation::Other(-1)));
    }

    #[test]
    fn homing_methods() {
        assert!(homing_method::is_standard(homing_method::INDEX_POSITIVE));
        assert!(homing_method::is_standard(homing_method::CURRENT_POSITION));
        assert!(!homing_method::is_standard(15));
        assert!(!homing_method::is_standard(36));
        assert!(homing_method::is_manufacturer_specific(-1));
        assert!(homing_method::HOME_SWITCH.contains(&21));
    }

    fn any_state() -> impl Strategy<Value = PowerState> {
        (0usize..8).prop_map(|i| PowerState::ALL[i])
    }

    fn any_flags() -> impl Strategy<Value = StatusFlags> {
        any::<u16>().prop_map(StatusFlags::from_bits)
    }

    proptest! {
        #[test]
        fn statusword_encode_decode_is_identity(s in any_state(), f in any_flags()) {
            let sw = Statusword::encode(s, f);
            prop_assert_eq!(sw.power_state(), Some(s));
            prop_assert_eq!(sw.flags(), f);
        }

        #[test]
        fn at_most_one_state_matches(raw in any::<u16>()) {
            let n = PowerState::ALL.iter().filter(|s| { let (m, v) = s.pattern(); raw & m == v }).count();
            prop_assert!(n <= 1);
        }

        #[test]
        fn mode_i8_round_trip(raw in any::<i8>()) {
            let m = ModeOfOperation::from_i8(raw);
            prop_assert_eq!(m.to_i8(), raw);
            prop_assert_eq!(ModeOfOperation::from_i8(m.to_i8()), m);
        }

        #[test]
        fn transitions_are_total_and_numbered(s in any_state(), c in any::<u16>(), p in any::<u16>(), fault: bool, stopped: bool, code in any::<i16>()) {
            let inputs = DriveInputs { controlword: cw(c), previous: cw(p), fault, motion_stopped: stopped };
            let step = transition_with(s, &inputs, QuickStopOption::from_code(code));
            if let Some(t) = step.transition {
                prop_assert!((1..=16).contains(&t.0));
            } else {
                prop_assert_eq!(step.state, s);
                prop_assert!(step.actions.is_empty());
            }
        }

        #[test]
        fn master_reaches_operation_enabled_from_anywhere(s in any_state(), p in any::<u16>()) {
            let mut state = s;
            let mut prev = cw(p);
            for _ in 0..12 {
                let next = next_controlword(state, Target::OperationEnabled, prev);
                state = transition(state, next, prev, false).state;
                prev = next;
            }
            prop_assert_eq!(state, PowerState::OperationEnabled);
            // Bits outside the command survive the walk.
            prop_assert_eq!(prev.0 & !Controlword::COMMAND_MASK, p & !Controlword::COMMAND_MASK);
        }
    }
}
