//! H.264 for the site cameras: an encoder that takes RGB frames and gives Annex B access
//! units (SPS and PPS before every key frame, so that a receiver can join or recover at any
//! key frame), a decoder that gives RGB back, and PSNR to say how close they are.

use openh264::OpenH264API;
use openh264::encoder::{
    BitRate, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, RateControlMode,
    UsageType,
};
use openh264::formats::{RgbSliceU8, YUVBuffer, YUVSource as _};

use crate::VideoError;

/// What the encoder aims at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncoderSettings {
    pub bitrate_bps: u32,
    pub rate_hz: f64,
    /// A key frame at least this often (frames): how soon a receiver recovers after a loss.
    pub key_frame_interval: u32,
    /// Temporal layers (1–4): with two, every other frame is a non-reference frame
    /// (`nal_ref_idc` 0) that no later frame is predicted from, so that losing it costs that
    /// frame alone and not the frames up to the next key frame.
    pub temporal_layers: u8,
}

impl EncoderSettings {
    /// 800 kbit/s, a key frame a second, two temporal layers.
    pub fn for_rate(rate_hz: f64) -> Self {
        Self {
            bitrate_bps: 800_000,
            rate_hz,
            key_frame_interval: rate_hz.round().max(1.0) as u32,
            temporal_layers: 2,
        }
    }
}

/// One encoded frame: an access unit in Annex B (start codes before each NAL unit).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AccessUnit {
    pub annexb: Vec<u8>,
    pub key: bool,
}

/// The H.264 encoder of one camera's frames.
pub struct H264Encoder {
    inner: Encoder,
    width: u32,
    height: u32,
    temporal_layers: u8,
}

impl std::fmt::Debug for H264Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Encoder")
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

fn codec_error(e: impl std::fmt::Display) -> VideoError {
    VideoError::Codec(e.to_string())
}

/// Checks that `rgb` is a `width`×`height` RGB frame.
fn check_size(rgb: &[u8], width: u32, height: u32) -> Result<(), VideoError> {
    let want = width as usize * height as usize * 3;
    if rgb.len() == want {
        Ok(())
    } else {
        Err(VideoError::FrameSize {
            got: rgb.len(),
            want,
            width,
            height,
        })
    }
}

impl H264Encoder {
    pub fn new(width: u32, height: u32, s: &EncoderSettings) -> Result<Self, VideoError> {
        if !width.is_multiple_of(2) || !height.is_multiple_of(2) || width < 16 || height < 16 {
            return Err(VideoError::Codec(format!(
                "{width}×{height}: H.264 4:2:0 needs an even size of 16 px or more"
            )));
        }
        let config = EncoderConfig::new()
            .usage_type(UsageType::CameraVideoRealTime)
            .rate_control_mode(RateControlMode::Bitrate)
            .bitrate(BitRate::from_bps(s.bitrate_bps))
            .max_frame_rate(FrameRate::from_hz(s.rate_hz as f32))
            .intra_frame_period(IntraFramePeriod::from_num_frames(
                s.key_frame_interval.max(1),
            ))
            // The encoder holds the bitrate only where it may skip a frame to do so.
            .skip_frames(true);
        let inner =
            Encoder::with_api_config(OpenH264API::from_source(), config).map_err(codec_error)?;
        let mut encoder = Self {
            inner,
            width,
            height,
            temporal_layers: s.temporal_layers.clamp(1, 4),
        };
        encoder.start()?;
        Ok(encoder)
    }

    /// Starts the encoder on a grey frame it throws away: the crate's encoder starts on its
    /// first frame, and only a started one takes the options its configuration lacks (the
    /// temporal layers, a bitrate). The first frame it is given is then a key frame.
    fn start(&mut self) -> Result<(), VideoError> {
        let grey = vec![128; self.width as usize * self.height as usize * 3];
        let yuv = YUVBuffer::from_rgb_source(RgbSliceU8::new(
            &grey,
            (self.width as usize, self.height as usize),
        ));
        self.inner.encode(&yuv).map_err(codec_error)?;
        self.apply_temporal_layers()?;
        self.inner.force_intra_frame();
        Ok(())
    }

    /// Sets the temporal layers on the started encoder (the crate's configuration has none:
    /// it sets one layer as it starts).
    fn apply_temporal_layers(&mut self) -> Result<(), VideoError> {
        if self.temporal_layers <= 1 {
            return Ok(());
        }
        // SAFETY: the encoder is started (it has encoded a frame); the option
        // ENCODER_OPTION_SVC_ENCODE_PARAM_EXT reads and takes an SEncParamExt, which lives
        // across both calls; OpenH264 copies it and keeps no pointer.
        #[allow(unsafe_code)]
        let rc = unsafe {
            let mut params = openh264_sys2::SEncParamExt::default();
            let api = self.inner.raw_api();
            let got = api.get_option(
                openh264_sys2::ENCODER_OPTION_SVC_ENCODE_PARAM_EXT,
                std::ptr::addr_of_mut!(params).cast(),
            );
            if got == 0 {
                params.iTemporalLayerNum = i32::from(self.temporal_layers);
                api.set_option(
                    openh264_sys2::ENCODER_OPTION_SVC_ENCODE_PARAM_EXT,
                    std::ptr::addr_of_mut!(params).cast(),
                )
            } else {
                got
            }
        };
        if rc == 0 {
            Ok(())
        } else {
            Err(VideoError::Codec(format!(
                "setting {} temporal layers: error {rc}",
                self.temporal_layers
            )))
        }
    }

    /// Aims the rate control at `bitrate_bps` from the next frame on, without a key frame
    /// (rate control moves it as the link's room changes).
    pub fn set_bitrate(&mut self, bitrate_bps: u32) -> Result<(), VideoError> {
        let mut info = openh264_sys2::SBitrateInfo {
            iLayer: openh264_sys2::SPATIAL_LAYER_ALL,
            iBitrate: i32::try_from(bitrate_bps).unwrap_or(i32::MAX),
        };
        // SAFETY: the encoder is initialised (its constructor succeeded), and the option
        // ENCODER_OPTION_BITRATE takes a pointer to an SBitrateInfo, which lives across the
        // call; OpenH264 copies it and keeps no pointer.
        #[allow(unsafe_code)]
        let rc = unsafe {
            self.inner.raw_api().set_option(
                openh264_sys2::ENCODER_OPTION_BITRATE,
                std::ptr::addr_of_mut!(info).cast(),
            )
        };
        if rc == 0 {
            Ok(())
        } else {
            Err(VideoError::Codec(format!(
                "setting the bitrate to {bitrate_bps} bit/s: error {rc}"
            )))
        }
    }

    /// Encodes one RGB frame (row-major, 3 bytes a pixel); `key` forces a key frame. None
    /// where the rate control skipped the frame to hold the bitrate.
    pub fn encode(&mut self, rgb: &[u8], key: bool) -> Result<Option<AccessUnit>, VideoError> {
        check_size(rgb, self.width, self.height)?;
        if key {
            self.inner.force_intra_frame();
        }
        let yuv = YUVBuffer::from_rgb_source(RgbSliceU8::new(
            rgb,
            (self.width as usize, self.height as usize),
        ));
        let bits = self.inner.encode(&yuv).map_err(codec_error)?;
        let key = matches!(bits.frame_type(), FrameType::IDR | FrameType::I);
        let au = (!matches!(bits.frame_type(), FrameType::Skip | FrameType::Invalid)).then(|| {
            AccessUnit {
                annexb: bits.to_vec(),
                key,
            }
        });
        Ok(au)
    }
}

/// A decoded frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbFrame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// The H.264 decoder of one stream.
pub struct H264Decoder {
    inner: openh264::decoder::Decoder,
}

impl std::fmt::Debug for H264Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Decoder").finish_non_exhaustive()
    }
}

impl H264Decoder {
    pub fn new() -> Result<Self, VideoError> {
        Ok(Self {
            inner: openh264::decoder::Decoder::new().map_err(codec_error)?,
        })
    }

    /// Decodes one access unit (Annex B); none while the decoder has no picture yet.
    pub fn decode(&mut self, annexb: &[u8]) -> Result<Option<RgbFrame>, VideoError> {
        let Some(yuv) = self.inner.decode(annexb).map_err(codec_error)? else {
            return Ok(None);
        };
        let (w, h) = yuv.dimensions();
        let mut rgb = vec![0; w * h * 3];
        yuv.write_rgb8(&mut rgb);
        Ok(Some(RgbFrame {
            width: w as u32,
            height: h as u32,
            rgb,
        }))
    }
}

/// Peak signal-to-noise ratio of two frames of the same size (dB; infinite when equal).
pub fn psnr_db(a: &[u8], b: &[u8]) -> Option<f64> {
    if a.len() != b.len() || a.is_empty() {
        return None;
    }
    let mse = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    Some(if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0 * 255.0 / mse).log10()
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) use vcr_tests::moving_picture as picture;

    #[test]
    fn frames_come_back_close_and_the_first_is_a_key_frame() {
        let (w, h) = (640, 480);
        let mut enc = H264Encoder::new(w, h, &EncoderSettings::for_rate(15.0)).unwrap();
        let mut dec = H264Decoder::new().unwrap();
        let mut worst = f64::INFINITY;
        for k in 0..20 {
            let rgb = picture(w, h, k);
            let au = enc.encode(&rgb, false).unwrap().expect("no frame skipped");
            // A key frame a second, as near as two temporal layers' pairs of frames let it.
            assert_eq!(au.key, k % 16 == 0, "frame {k}");
            let out = dec.decode(&au.annexb).unwrap().unwrap();
            assert_eq!((out.width, out.height), (w, h));
            worst = worst.min(psnr_db(&rgb, &out.rgb).unwrap());
        }
        assert!(worst > 30.0, "PSNR {worst} dB");
    }

    #[test]
    fn a_frame_of_the_wrong_size_is_refused_by_name() {
        let mut enc = H264Encoder::new(64, 48, &EncoderSettings::for_rate(15.0)).unwrap();
        let e = enc.encode(&[0; 10], false).unwrap_err();
        assert!(e.to_string().contains("64×48"), "{e}");
        assert!(H264Encoder::new(63, 48, &EncoderSettings::for_rate(15.0)).is_err());
        let mut dec = H264Decoder::new().unwrap();
        // Garbage is an error or no picture, never a panic.
        let _ = dec.decode(&[0, 0, 0, 1, 0x65, 1, 2, 3]);
    }

    #[test]
    fn a_lower_bitrate_set_while_running_gives_smaller_frames_without_a_key_frame() {
        let (w, h) = (320, 240);
        let settings = EncoderSettings {
            bitrate_bps: 1_500_000,
            key_frame_interval: 1000,
            ..EncoderSettings::for_rate(15.0)
        };
        let mut enc = H264Encoder::new(w, h, &settings).unwrap();
        // Before the first frame: taken after it.
        enc.set_bitrate(1_500_000).unwrap();
        let bytes = |enc: &mut H264Encoder, from: u32| -> (usize, bool) {
            let (mut n, mut key) = (0, false);
            for k in from..from + 30 {
                // Noise: a picture that takes every bit it is given.
                let mut x = 0x9e37_79b9_u32.wrapping_mul(k + 1);
                let noise: Vec<u8> = (0..w * h * 3)
                    .map(|_| {
                        x ^= x << 13;
                        x ^= x >> 17;
                        x ^= x << 5;
                        x as u8
                    })
                    .collect();
                if let Some(au) = enc.encode(&noise, false).unwrap() {
                    n += au.annexb.len();
                    key |= au.key && k > 0;
                }
            }
            (n, key)
        };
        let (high, _) = bytes(&mut enc, 0);
        enc.set_bitrate(150_000).unwrap();
        let _ = bytes(&mut enc, 30);
        let (low, key) = bytes(&mut enc, 60);
        assert!(!key, "a key frame after the change");
        assert!(
            low * 3 < high,
            "{high} bytes at 1.5 Mbit/s, {low} at 150 kbit/s"
        );
    }
}
