//! Any bytes through the framing buffer and both typed decoders, and every
//! data package through a long output recipe and an input recipe: must never
//! panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use s2s_rtde::codec::{FrameBuffer, FrameError, Reply, Request};
use s2s_rtde::vars::STD_OUTPUTS;
use s2s_rtde::{InputRecipe, InputState, InputVar, OutputRecipe, OutputVar, RobotState};

fuzz_target!(|data: &[u8]| {
    let mut outs: Vec<OutputVar> = STD_OUTPUTS.iter().map(|e| OutputVar::Std(e.2)).collect();
    outs.push(OutputVar::from_name("output_bit_register_64").unwrap());
    outs.push(OutputVar::from_name("input_double_register_24").unwrap());
    let short = OutputRecipe::new(2, 500.0, vec![OutputVar::from_name("output_bit_register_99").unwrap()]);
    let long = OutputRecipe::new(1, 500.0, outs);
    let input = InputRecipe::new(
        1,
        vec![
            InputVar::from_name("input_bit_register_64").unwrap(),
            InputVar::from_name("input_int_register_24").unwrap(),
        ],
    );
    let mut state = RobotState::default();
    let mut inputs = InputState::default();
    let mut fb = FrameBuffer::new();
    // feed in two chunks to exercise Incomplete
    let cut = data.first().map_or(0, |b| *b as usize).min(data.len());
    for chunk in [&data[..cut], &data[cut..]] {
        fb.extend_from_slice(chunk);
        loop {
            match fb.next_frame() {
                Ok(f) => {
                    let _ = Request::from_frame(f);
                    if let Ok(Reply::Data { payload, .. }) = Reply::from_frame(f) {
                        let _ = long.decode_into(payload, &mut state);
                        let _ = short.decode_into(payload, &mut state);
                        let _ = input.apply(payload, &mut inputs);
                    }
                    if let Ok(Reply::SetupOutputs { types, .. }) = Reply::from_frame(f) {
                        let _ = types.iter().count();
                    }
                }
                Err(FrameError::Incomplete { .. }) => break,
                Err(FrameError::Protocol(_)) => return,
            }
        }
    }
});
