//! Streaming inference: a ring buffer of the encoded images (neck and stereo features) of the
//! last `num_context` frames, so that a forecast after a new frame encodes only that frame's
//! images; everything downstream of the image encoder (forecaster, cost volumes, DepthNet,
//! pooling, 3D encoder, head) depends on the current geometry and runs every time.
//!
//! Exact: the image encoder is frozen and in eval mode (official-spec.md §1.6, §10), so a frame
//! encoded alone gives the features it gets inside the batched forward (tested below).
//! Frames are keyed by a caller-chosen string (a sample token, `seq/frame`), newest pushed last.
//!
//! Spec: official-spec.md §1 (data flow), §1.9 (shapes).

use std::collections::VecDeque;
use std::time::Instant;

use burn::prelude::*;

use crate::engine::Engine;
use crate::forecastocc::{
    EncodedFrames, EncodedImages, ForecastOccOutput, ForwardMode, SampleGeometry, StageTimes,
};

/// Why a streaming forecast could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StreamError {
    /// A frame of the window was never pushed or already left the buffer.
    #[error(
        "frame `{0}` is not in the stream buffer (push it first; the buffer keeps the last {1} frames)"
    )]
    MissingFrame(String, usize),
    /// The window has the wrong number of frames.
    #[error("a forecast takes {expected} frames (got {got})")]
    WrongFrameCount {
        /// Frames the model takes.
        expected: usize,
        /// Frames given.
        got: usize,
    },
}

/// The encoded-frame ring buffer of one stream (batch 1).
pub struct StreamingForecaster<'m> {
    engine: &'m Engine,
    frames: VecDeque<(String, EncodedImages)>,
}

impl<'m> StreamingForecaster<'m> {
    /// An empty buffer holding up to `model.num_context` frames.
    pub fn new(engine: &'m Engine) -> Self {
        Self {
            engine,
            frames: VecDeque::with_capacity(engine.model().num_context + 1),
        }
    }

    /// Frames the buffer holds at most.
    pub fn capacity(&self) -> usize {
        self.engine.model().num_context
    }

    /// Keys in the buffer, oldest first.
    pub fn keys(&self) -> Vec<&str> {
        self.frames.iter().map(|(k, _)| k.as_str()).collect()
    }

    /// True when frame `key` is buffered.
    pub fn contains(&self, key: &str) -> bool {
        self.frames.iter().any(|(k, _)| k == key)
    }

    /// Encodes one frame's camera images `[n_cams, 3, h, w]` and buffers it as the newest frame
    /// (dropping the oldest when full); a key already buffered is not encoded again. Returns
    /// the seconds spent encoding (0 when it was buffered).
    pub fn push(&mut self, key: &str, images: Tensor<4>) -> f64 {
        if self.contains(key) {
            return 0.0;
        }
        let t = Instant::now();
        let enc = self.engine.encode_images(images);
        let secs = t.elapsed().as_secs_f64();
        self.frames.push_back((key.to_string(), enc));
        while self.frames.len() > self.capacity() {
            self.frames.pop_front();
        }
        secs
    }

    /// Forecast for the window `keys` (frames `[t, t-1, ..., t-f+1]`, newest first, as
    /// [`crate::ForecastOccInput::images`]) with its geometry. `times.image_encoder_s` is left
    /// to the caller (see [`Self::push`]).
    ///
    /// # Errors
    /// A key that is not buffered, or the wrong number of keys.
    pub fn forecast(
        &self,
        keys: &[&str],
        geometry: &SampleGeometry,
        times: &mut StageTimes,
    ) -> Result<ForecastOccOutput, StreamError> {
        let f = self.engine.model().num_context;
        if keys.len() != f {
            return Err(StreamError::WrongFrameCount {
                expected: f,
                got: keys.len(),
            });
        }
        let mut necks = Vec::with_capacity(f);
        let mut stereos = Vec::with_capacity(f);
        for key in keys {
            let (_, enc) = self
                .frames
                .iter()
                .find(|(k, _)| k == key)
                .ok_or_else(|| StreamError::MissingFrame(key.to_string(), f))?;
            necks.push(enc.neck.clone().unsqueeze_dim::<5>(0).unsqueeze_dim::<6>(0));
            stereos.push(
                enc.stereo
                    .clone()
                    .unsqueeze_dim::<5>(0)
                    .unsqueeze_dim::<6>(0),
            );
        }
        let frames = EncodedFrames {
            neck: Tensor::cat(necks, 1),
            stereo: Tensor::cat(stereos, 1),
        };
        Ok(self.engine.forward_features(
            frames,
            None,
            std::slice::from_ref(geometry),
            ForwardMode::Inference,
            times,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ForecastOccConfig, synthetic_input};

    #[test]
    fn streamed_forecast_equals_the_batched_forward() {
        let d = Device::flex();
        let cfg = ForecastOccConfig::tiny();
        let model = cfg.init(&d);
        let input = synthetic_input(&cfg, 1, false, &d);
        let engine = Engine::new(model.clone(), crate::KernelMode::Fast);
        assert!(engine.cpu().is_some(), "the CPU engine runs the stream");
        let reference = engine.forward(&input, ForwardMode::Inference).future_logits;
        let [_, f, n, _, h, w] = input.images.dims();
        let mut stream = StreamingForecaster::new(&engine);
        // push oldest first: frame index f-1 is t-3
        let keys: Vec<String> = (0..f).map(|k| format!("frame-{k}")).collect();
        for k in (0..f).rev() {
            let img = input.images.clone().narrow(1, k, 1).reshape([n, 3, h, w]);
            assert!(stream.push(&keys[k], img.clone()) > 0.0);
            assert_eq!(stream.push(&keys[k], img), 0.0, "already buffered");
        }
        let window: Vec<&str> = keys.iter().map(|s| s.as_str()).collect();
        let out = stream
            .forecast(&window, &input.geometry[0], &mut StageTimes::default())
            .expect("all frames buffered");
        // other batch shapes, so other summation orders: two f32 paths of one computation
        let diff = crate::tolerance::relative_deviation(out.future_logits, reference.clone());
        let bound = crate::tolerance::model_budget(&model, &cfg).between_two_f32_paths();
        eprintln!("streamed vs batched: rel diff {diff:.2e}, bound {bound:.2e}");
        assert!(
            diff <= bound,
            "streamed vs batched: {diff:.3e} > {bound:.3e}"
        );

        // a new frame pushes the oldest out
        stream.push(
            "frame-new",
            input.images.clone().narrow(1, 0, 1).reshape([n, 3, h, w]),
        );
        assert_eq!(stream.keys().len(), f);
        assert!(!stream.contains(&keys[f - 1]));
        let err = stream
            .forecast(&window, &input.geometry[0], &mut StageTimes::default())
            .unwrap_err();
        assert_eq!(err, StreamError::MissingFrame(keys[f - 1].clone(), f));
        assert!(matches!(
            stream.forecast(&window[..2], &input.geometry[0], &mut StageTimes::default()),
            Err(StreamError::WrongFrameCount { .. })
        ));
    }
}
