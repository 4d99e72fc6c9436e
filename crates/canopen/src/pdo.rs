//! PDOs: the SDO writes that configure one (CiA 301's order: disable, clear the mapping, map,
//! count, transmission type and event timer, enable) and packing mapped values into a frame
//! and out of one.

use crate::CanFrame;

/// Receive (the node takes it) or transmit (the node sends it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PdoDirection {
    Receive,
    Transmit,
}

/// One mapped object: index, sub-index and its length in bits (a multiple of 8 here).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MapEntry {
    pub index: u16,
    pub sub: u8,
    pub bits: u8,
}

impl MapEntry {
    /// The mapping parameter's value: index, sub-index, length.
    pub fn value(self) -> u32 {
        (u32::from(self.index) << 16) | (u32::from(self.sub) << 8) | u32::from(self.bits)
    }
}

/// The most objects one PDO maps (eight bytes of one byte each).
pub const MAX_ENTRIES: usize = 8;

/// One PDO as the master configures it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pdo {
    pub direction: PdoDirection,
    /// 1..=512: the PDO's number (its parameters at 0x1400/0x1800 + number − 1).
    pub number: u16,
    pub cob_id: u16,
    /// 1..=240: every n-th SYNC; 254/255: event-driven.
    pub transmission_type: u8,
    /// Event-driven PDOs (and a transmit PDO's timer) every this many ms; 0 for none.
    pub event_timer_ms: u16,
    pub entries: [Option<MapEntry>; MAX_ENTRIES],
}

/// One SDO write: index, sub-index, value and its size in bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Write {
    pub index: u16,
    pub sub: u8,
    pub value: u32,
    pub size: u8,
}

impl Write {
    /// The value's little-endian bytes, as the download carries them.
    pub fn bytes(&self) -> ([u8; 4], usize) {
        (self.value.to_le_bytes(), usize::from(self.size))
    }
}

/// Bit 31 of a PDO's COB-ID: the PDO does not exist (disabled).
pub const COB_ID_INVALID: u32 = 1 << 31;

/// Why a PDO cannot be configured or packed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PdoError {
    #[error("PDO number {0} is outside 1..=512")]
    Number(u16),
    #[error(
        "a mapping of {bits} bits ({index:#06x}:{sub}) is not a whole number of bytes from 8 to 32"
    )]
    Bits { index: u16, sub: u8, bits: u8 },
    #[error("the mapping spans {0} bytes, more than a frame's 8")]
    TooLong(usize),
    #[error("a frame of {got} bytes for a PDO mapping {want}")]
    Length { got: u8, want: usize },
}

impl Pdo {
    fn mapped(&self) -> impl Iterator<Item = MapEntry> + '_ {
        self.entries.iter().flatten().copied()
    }

    /// The mapped objects' length in bytes, checked.
    pub fn len_bytes(&self) -> Result<usize, PdoError> {
        let mut total = 0;
        for e in self.mapped() {
            if e.bits % 8 != 0 || !(8..=32).contains(&e.bits) {
                return Err(PdoError::Bits {
                    index: e.index,
                    sub: e.sub,
                    bits: e.bits,
                });
            }
            total += usize::from(e.bits / 8);
        }
        if total > 8 {
            return Err(PdoError::TooLong(total));
        }
        Ok(total)
    }

    /// The writes that configure it, in CiA 301's order.
    pub fn configuration(&self) -> Result<([Write; 6 + MAX_ENTRIES], usize), PdoError> {
        if !(1..=512).contains(&self.number) {
            return Err(PdoError::Number(self.number));
        }
        self.len_bytes()?;
        let (comm, map) = match self.direction {
            PdoDirection::Receive => (0x1400, 0x1600),
            PdoDirection::Transmit => (0x1800, 0x1a00),
        };
        let (comm, map) = (comm + self.number - 1, map + self.number - 1);
        let cob = u32::from(self.cob_id);
        let mut out = [Write {
            index: 0,
            sub: 0,
            value: 0,
            size: 0,
        }; 6 + MAX_ENTRIES];
        let mut n = 0;
        let mut push = |w: Write| {
            out[n] = w;
            n += 1;
        };
        let w = |index, sub, value, size| Write {
            index,
            sub,
            value,
            size,
        };
        push(w(comm, 1, cob | COB_ID_INVALID, 4));
        push(w(map, 0, 0, 1));
        let mut count = 0u32;
        for (k, e) in self.mapped().enumerate() {
            push(w(map, (k + 1) as u8, e.value(), 4));
            count += 1;
        }
        push(w(map, 0, count, 1));
        push(w(comm, 2, u32::from(self.transmission_type), 1));
        push(w(comm, 5, u32::from(self.event_timer_ms), 2));
        push(w(comm, 1, cob, 4));
        Ok((out, n))
    }

    /// The mapped values (little-endian, each its mapping's width) in one frame.
    pub fn pack(&self, values: &[u32]) -> Result<CanFrame, PdoError> {
        let len = self.len_bytes()?;
        let mut data = [0u8; 8];
        let mut at = 0;
        for (e, v) in self
            .mapped()
            .zip(values.iter().chain(core::iter::repeat(&0)))
        {
            let n = usize::from(e.bits / 8);
            data[at..at + n].copy_from_slice(&v.to_le_bytes()[..n]);
            at += n;
        }
        Ok(CanFrame::new(self.cob_id, &data[..len]))
    }

    /// The mapped values out of a frame, into `out` in mapping order: how many.
    pub fn unpack(&self, f: &CanFrame, out: &mut [u32; MAX_ENTRIES]) -> Result<usize, PdoError> {
        let len = self.len_bytes()?;
        if usize::from(f.len) != len {
            return Err(PdoError::Length {
                got: f.len,
                want: len,
            });
        }
        let mut at = 0;
        let mut k = 0;
        for e in self.mapped() {
            let n = usize::from(e.bits / 8);
            let mut b = [0u8; 4];
            b[..n].copy_from_slice(&f.data[at..at + n]);
            out[k] = u32::from_le_bytes(b);
            at += n;
            k += 1;
        }
        Ok(k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn valve_rpdo() -> Pdo {
        let mut entries = [None; MAX_ENTRIES];
        entries[0] = Some(MapEntry {
            index: 0x6040,
            sub: 0,
            bits: 16,
        });
        entries[1] = Some(MapEntry {
            index: 0x6300,
            sub: 1,
            bits: 16,
        });
        Pdo {
            direction: PdoDirection::Receive,
            number: 1,
            cob_id: 0x205,
            transmission_type: 1,
            event_timer_ms: 0,
            entries,
        }
    }

    #[test]
    fn configuration_follows_cia_301s_order_and_values_pack_both_ways() {
        let p = valve_rpdo();
        let (writes, n) = p.configuration().unwrap();
        let w = &writes[..n];
        assert_eq!(n, 8);
        assert_eq!((w[0].index, w[0].sub, w[0].value), (0x1400, 1, 0x8000_0205));
        assert_eq!((w[1].index, w[1].sub, w[1].value), (0x1600, 0, 0));
        assert_eq!(w[2].value, 0x6040_0010);
        assert_eq!(w[3].value, 0x6300_0110);
        assert_eq!((w[4].index, w[4].sub, w[4].value), (0x1600, 0, 2));
        assert_eq!((w[7].index, w[7].sub, w[7].value), (0x1400, 1, 0x205));
        let f = p.pack(&[0x000f, 0xfff0]).unwrap();
        assert_eq!(f.payload(), &[0x0f, 0x00, 0xf0, 0xff]);
        let mut out = [0; MAX_ENTRIES];
        assert_eq!(p.unpack(&f, &mut out), Ok(2));
        assert_eq!(&out[..2], &[0x000f, 0xfff0]);
        assert_eq!(
            p.unpack(&CanFrame::new(0x205, &[1, 2, 3]), &mut out),
            Err(PdoError::Length { got: 3, want: 4 })
        );
        let mut bad = p;
        bad.entries[2] = Some(MapEntry {
            index: 0x6301,
            sub: 1,
            bits: 12,
        });
        assert!(matches!(
            bad.configuration(),
            Err(PdoError::Bits { bits: 12, .. })
        ));
        bad.number = 0;
        assert_eq!(bad.configuration().unwrap_err(), PdoError::Number(0));
    }
}
