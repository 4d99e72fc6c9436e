//! Bus load: how many bits a classic CAN frame with an 11-bit identifier takes on the wire,
//! nominal and with the worst case of stuff bits, and the share of a bitrate a set of periodic
//! frames uses (after Davis, Burns, Bril and Lukkien, "Controller Area Network (CAN)
//! schedulability analysis", 2007).

/// Bits of a standard data frame with `len` data bytes, the 3-bit interframe space included:
/// without stuff bits, and with the most the 34 + 8·len stuffed bits can need.
pub const fn frame_bits(len: u8, worst_case_stuffing: bool) -> u32 {
    let n = if len > 8 { 8 } else { len as u32 };
    let nominal = 47 + 8 * n;
    if worst_case_stuffing {
        nominal + (34 + 8 * n - 1) / 4
    } else {
        nominal
    }
}

/// One periodic frame: its data length and how often it is sent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Periodic {
    pub len: u8,
    pub per_s: f64,
}

/// Frames per second and the share (0..1) of `bitrate` they take, worst-case stuffing.
pub fn load(frames: &[Periodic], bitrate: u32) -> (f64, f64) {
    let mut per_s = 0.0;
    let mut bits_per_s = 0.0;
    for f in frames {
        per_s += f.per_s;
        bits_per_s += f.per_s * f64::from(frame_bits(f.len, true));
    }
    (per_s, bits_per_s / f64::from(bitrate.max(1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_lengths_are_the_textbook_ones() {
        // An 8-byte frame: 111 bits bare, 135 with worst-case stuffing; an empty one 47 and 55.
        assert_eq!(frame_bits(8, false), 111);
        assert_eq!(frame_bits(8, true), 135);
        assert_eq!(frame_bits(0, false), 47);
        assert_eq!(frame_bits(0, true), 55);
        assert_eq!(
            frame_bits(12, true),
            135,
            "classic CAN carries eight bytes at most"
        );
        // 1000 eight-byte frames a second at 500 kbit/s: 27 % of the bus.
        let (n, share) = load(
            &[Periodic {
                len: 8,
                per_s: 1000.0,
            }],
            500_000,
        );
        assert!((n - 1000.0).abs() < 1e-12);
        assert!((share - 0.27).abs() < 1e-12);
    }
}
