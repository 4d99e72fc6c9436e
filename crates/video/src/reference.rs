//! Which frames an H.264 frame is predicted from, read from its parameter sets and slice header
//! (h264-reader): a receiver that lost a frame goes on at the next frame that did not depend on
//! it, instead of showing nothing until a key frame.
//!
//! H.264 says it in `frame_num` (ISO/IEC 14496-10 §7.4.3): each frame carries one more than the
//! last reference frame's (a non-reference frame, `nal_ref_idc` 0, leaves it as it was). So a
//! frame whose `frame_num` follows the last reference frame the decoder has is whole with what
//! it has, whatever non-reference frames were lost before it; one that skips a number lost a
//! reference frame, and the stream waits for a key frame.

use h264_reader::Context;
use h264_reader::nal::pps::PicParameterSet;
use h264_reader::nal::slice::SliceHeader;
use h264_reader::nal::sps::SeqParameterSet;
use h264_reader::nal::{Nal as _, NalHeader, RefNal, UnitType};

/// What a frame's first slice says of its place in the chain of references.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameRefs {
    /// An IDR picture: it needs nothing before it.
    pub idr: bool,
    /// Later frames may be predicted from it (`nal_ref_idc` > 0).
    pub reference: bool,
    pub frame_num: u16,
    /// `MaxFrameNum` of its sequence: where `frame_num` wraps.
    pub max_frame_num: u32,
}

impl FrameRefs {
    /// Whether this frame follows a decoder whose last reference frame is `last` without a
    /// reference frame missing between them.
    fn follows(&self, last: LastReference) -> bool {
        last.max_frame_num == self.max_frame_num
            && u32::from(self.frame_num) == (u32::from(last.frame_num) + 1) % self.max_frame_num
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct LastReference {
    frame_num: u16,
    max_frame_num: u32,
}

/// Where the decoder stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Chain {
    /// Nothing decoded yet, or a reference frame lost: only a key frame helps.
    Broken,
    /// Every frame since the last key frame was taken; the last reference frame, where its
    /// header was read.
    Whole(Option<LastReference>),
    /// Something was lost since `last`: the next frame's `frame_num` says whether it was a
    /// reference frame.
    Doubtful(LastReference),
}

/// A stream's chain of reference frames, as its receiver decides which whole frames the
/// decoder can take.
#[derive(Debug)]
pub struct ReferenceChain {
    params: Context,
    chain: Chain,
    /// Frames taken after a loss that only non-reference frames had suffered.
    pub recovered: u64,
}

impl Default for ReferenceChain {
    fn default() -> Self {
        Self {
            params: Context::new(),
            chain: Chain::Broken,
            recovered: 0,
        }
    }
}

impl ReferenceChain {
    /// Whether only a key frame can be decoded now: the time to ask for one.
    pub fn awaiting_key(&self) -> bool {
        self.chain == Chain::Broken
    }

    /// A packet or a frame was lost.
    pub fn lost(&mut self) {
        self.chain = match self.chain {
            Chain::Whole(Some(last)) | Chain::Doubtful(last) => Chain::Doubtful(last),
            Chain::Whole(None) | Chain::Broken => Chain::Broken,
        };
    }

    /// Whether the decoder can take `annexb`, a whole frame, after what it has taken; the
    /// chain then counts it as taken. A frame whose header cannot be read is taken only where
    /// nothing was lost since the last key frame.
    pub fn take(&mut self, annexb: &[u8], key: bool) -> bool {
        let refs = self.read(annexb);
        let take = match (self.chain, refs) {
            (_, Some(r)) if r.idr => true,
            (_, None) if key => true,
            (Chain::Whole(_), _) => true,
            (Chain::Doubtful(last), Some(r)) if r.follows(last) => {
                self.recovered += 1;
                true
            }
            (Chain::Doubtful(_) | Chain::Broken, _) => false,
        };
        self.chain = match (take, refs, self.chain) {
            (false, _, _) => Chain::Broken,
            (true, Some(r), _) if r.reference => Chain::Whole(Some(LastReference {
                frame_num: r.frame_num,
                max_frame_num: r.max_frame_num,
            })),
            (true, Some(_), Chain::Whole(last)) => Chain::Whole(last),
            (true, Some(_), Chain::Doubtful(last)) => Chain::Whole(Some(last)),
            (true, _, _) => Chain::Whole(None),
        };
        take
    }

    /// Reads the parameter sets of `annexb` into the chain's and returns its first slice's
    /// place; none where it has no slice or its header does not parse.
    pub fn read(&mut self, annexb: &[u8]) -> Option<FrameRefs> {
        for nal in nal_units(annexb) {
            let Ok(header) = NalHeader::new(nal[0]) else {
                continue;
            };
            let unit = RefNal::new(nal, &[], true);
            match header.nal_unit_type() {
                UnitType::SeqParameterSet => {
                    if let Ok(sps) = SeqParameterSet::from_bits(unit.rbsp_bits()) {
                        self.params.put_seq_param_set(sps);
                    }
                }
                UnitType::PicParameterSet => {
                    if let Ok(pps) = PicParameterSet::from_bits(&self.params, unit.rbsp_bits()) {
                        self.params.put_pic_param_set(pps);
                    }
                }
                t @ (UnitType::SliceLayerWithoutPartitioningIdr
                | UnitType::SliceLayerWithoutPartitioningNonIdr) => {
                    let mut bits = unit.rbsp_bits();
                    let (slice, sps, _) =
                        SliceHeader::from_bits(&self.params, &mut bits, header, None).ok()?;
                    return Some(FrameRefs {
                        idr: t == UnitType::SliceLayerWithoutPartitioningIdr,
                        reference: header.nal_ref_idc() > 0,
                        frame_num: slice.frame_num,
                        max_frame_num: 1 << sps.log2_max_frame_num(),
                    });
                }
                _ => {}
            }
        }
        None
    }
}

/// The NAL units of an Annex B byte stream (between start codes, trailing zeros left to the
/// parser, which reads the RBSP's stop bit), none empty.
pub(crate) fn nal_units(annexb: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut starts = Vec::new();
    let mut k = 0;
    while k + 3 <= annexb.len() {
        if annexb[k..k + 3] == [0, 0, 1] {
            starts.push(k + 3);
            k += 3;
        } else {
            k += 1;
        }
    }
    let ends: Vec<usize> = starts
        .iter()
        .skip(1)
        .map(|&s| s - 3)
        .chain(std::iter::once(annexb.len()))
        .collect();
    starts
        .into_iter()
        .zip(ends)
        .map(move |(s, e)| &annexb[s..e.max(s)])
        .filter(|n| !n.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{EncoderSettings, H264Decoder, H264Encoder, tests::picture};

    fn frames(settings: &EncoderSettings, n: u32) -> Vec<Vec<u8>> {
        let (w, h) = (320, 240);
        let mut enc = H264Encoder::new(w, h, settings).unwrap();
        (0..n)
            .filter_map(|k| enc.encode(&picture(w, h, k), false).unwrap())
            .map(|au| au.annexb)
            .collect()
    }

    #[test]
    fn two_temporal_layers_make_every_other_frame_one_nothing_is_predicted_from() {
        let aus = frames(&EncoderSettings::for_rate(15.0), 30);
        let mut chain = ReferenceChain::default();
        let refs: Vec<FrameRefs> = aus.iter().map(|a| chain.read(a).unwrap()).collect();
        assert!(refs[0].idr);
        let non_ref = refs.iter().filter(|r| !r.reference).count();
        assert!(
            (12..=16).contains(&non_ref),
            "{non_ref} of 30 non-reference"
        );
        let one = frames(
            &EncoderSettings {
                temporal_layers: 1,
                ..EncoderSettings::for_rate(15.0)
            },
            30,
        );
        let mut chain = ReferenceChain::default();
        assert!(one.iter().all(|a| chain.read(a).unwrap().reference));
    }

    #[test]
    fn a_lost_non_reference_frame_costs_itself_alone_and_a_lost_reference_frame_the_rest() {
        let aus = frames(&EncoderSettings::for_rate(15.0), 14);
        let mut probe = ReferenceChain::default();
        let refs: Vec<FrameRefs> = aus.iter().map(|a| probe.read(a).unwrap()).collect();
        let lost_non_ref = (1..10).find(|&k| !refs[k].reference).unwrap();
        let lost_ref = (lost_non_ref + 2..12).find(|&k| refs[k].reference).unwrap();
        let mut chain = ReferenceChain::default();
        let mut dec = H264Decoder::new().unwrap();
        let mut shown = Vec::new();
        for (k, au) in aus.iter().enumerate() {
            if k == lost_non_ref || k == lost_ref {
                chain.lost();
                continue;
            }
            if chain.take(au, k == 0) {
                // The decoder takes every frame the chain lets through.
                assert!(dec.decode(au).unwrap().is_some(), "frame {k}");
                shown.push(k);
            }
        }
        let want: Vec<usize> = (0..lost_ref).filter(|&k| k != lost_non_ref).collect();
        assert_eq!(shown, want);
        assert_eq!(chain.recovered, 1);
        assert!(chain.awaiting_key());
    }

    #[test]
    fn a_frame_whose_header_does_not_parse_is_taken_only_while_nothing_was_lost() {
        let aus = frames(&EncoderSettings::for_rate(15.0), 3);
        let mut chain = ReferenceChain::default();
        assert!(
            !chain.take(&[0, 0, 1, 0x41, 0xff], false),
            "nothing before a key frame"
        );
        assert!(chain.take(&aus[0], true));
        assert!(chain.take(&[0, 0, 1, 0x41, 0xff], false));
        chain.lost();
        assert!(chain.awaiting_key(), "no reference to judge by");
        assert!(!chain.take(&aus[1], false));
        for garbage in [&[][..], &[0, 0, 1], &[0, 0, 1, 0x65], &[0xff; 40]] {
            let _ = chain.read(garbage);
        }
    }
}
