//! Emergency messages: a node's error code, its error register and the manufacturer's bytes,
//! said in words (CiA 301's code classes and register bits).

use crate::{CanFrame, cob, node_of};

/// CiA 301's error code for a life guard or heartbeat error (a consumer's timeout).
pub const HEARTBEAT_ERROR: u16 = 0x8130;

/// One EMCY message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Emergency {
    pub node: u8,
    /// 0x0000 when an error was reset (no error).
    pub error_code: u16,
    /// Object 0x1001's bits.
    pub register: u8,
    pub manufacturer: [u8; 5],
}

/// The error register's bits (object 0x1001), lowest first.
pub const REGISTER_BITS: [&str; 8] = [
    "generic",
    "current",
    "voltage",
    "temperature",
    "communication",
    "device profile",
    "reserved",
    "manufacturer",
];

impl Emergency {
    /// An EMCY frame read back; `Ok(None)` for a frame that is not one (SYNC shares the
    /// function code, on node id 0).
    pub fn decode(f: &CanFrame) -> Result<Option<Self>, EmcyError> {
        let Some(node) = node_of(f.id, cob::EMCY) else {
            return Ok(None);
        };
        if f.len != 8 {
            return Err(EmcyError::Length { node, len: f.len });
        }
        let d = f.data;
        Ok(Some(Self {
            node,
            error_code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            manufacturer: [d[3], d[4], d[5], d[6], d[7]],
        }))
    }

    pub fn frame(&self) -> CanFrame {
        let [lo, hi] = self.error_code.to_le_bytes();
        let m = self.manufacturer;
        CanFrame::new(
            cob::EMCY + u16::from(self.node),
            &[lo, hi, self.register, m[0], m[1], m[2], m[3], m[4]],
        )
    }

    /// The error code in CiA 301's words: the specific codes it names, else the code's class.
    pub fn error_words(&self) -> &'static str {
        match self.error_code {
            0x0000 => "error reset or no error",
            0x8110 => "CAN overrun (objects lost)",
            0x8120 => "CAN in error passive mode",
            HEARTBEAT_ERROR => "life guard or heartbeat error",
            0x8140 => "recovered from bus off",
            0x8150 => "CAN-ID collision",
            0x8210 => "PDO not processed due to length error",
            0x8220 => "PDO length exceeded",
            0x8240 => "unexpected SYNC data length",
            0x8250 => "RPDO timeout",
            c => match c >> 8 {
                0x10 => "generic error",
                0x20..=0x23 => "current",
                0x30..=0x33 => "voltage",
                0x40..=0x42 => "temperature",
                0x50 => "device hardware",
                0x60..=0x63 => "device software",
                0x70 => "additional modules",
                0x80..=0x82 => "monitoring or communication",
                0x90 => "external error",
                0xf0 => "additional functions",
                0xff => "device specific",
                _ => "an error code CiA 301 does not list",
            },
        }
    }

    /// The names of the register's bits that are set, lowest first.
    pub fn register_words(&self) -> impl Iterator<Item = &'static str> + '_ {
        REGISTER_BITS
            .iter()
            .enumerate()
            .filter(|(k, _)| self.register & (1 << k) != 0)
            .map(|(_, n)| *n)
    }
}

impl core::fmt::Display for Emergency {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "node {} emergency {:#06x} ({}), error register {:#04x}",
            self.node,
            self.error_code,
            self.error_words(),
            self.register
        )?;
        let mut words = self.register_words().peekable();
        if words.peek().is_some() {
            f.write_str(" (")?;
            for (k, w) in words.enumerate() {
                if k > 0 {
                    f.write_str(", ")?;
                }
                f.write_str(w)?;
            }
            f.write_str(")")?;
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum EmcyError {
    #[error("an EMCY frame of {len} bytes from node {node} (8 expected)")]
    Length { node: u8, len: u8 },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn emergencies_round_trip_and_are_said_in_words() {
        let e = Emergency {
            node: 0x11,
            error_code: 0x8130,
            register: 0x11,
            manufacturer: [1, 2, 3, 4, 5],
        };
        assert_eq!(e.frame().id, 0x091);
        assert_eq!(Emergency::decode(&e.frame()), Ok(Some(e)));
        assert_eq!(e.error_words(), "life guard or heartbeat error");
        let words: [&str; 2] = [
            e.register_words().next().unwrap(),
            e.register_words().nth(1).unwrap(),
        ];
        assert_eq!(words, ["generic", "communication"]);
        let hot = Emergency {
            error_code: 0x4210,
            ..e
        };
        assert_eq!(hot.error_words(), "temperature");
        assert_eq!(Emergency::decode(&crate::nmt::sync()), Ok(None));
        assert_eq!(
            Emergency::decode(&CanFrame::new(0x085, &[1, 2])),
            Err(EmcyError::Length { node: 5, len: 2 })
        );
    }
}
