//! Arbitrary bytes through what the server does with every websocket frame before the model sees it:
//! msgpack decoding (depth-limited) and request validation into an [`Observation`]. Neither may panic,
//! hang or allocate beyond the frame; a request that validates must re-encode (the client's
//! `to_request`) to one that validates to the same observation, pose quaternions aside (they are
//! normalized and re-sent as f32).

#![no_main]

use bridgevla_serve::{Observation, wire};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(value) = wire::decode(data) else {
        return;
    };
    let Ok(obs) = Observation::from_request(&value) else {
        return;
    };
    let bytes = wire::encode(&obs.to_request()).expect("a validated request encodes");
    let again = Observation::from_request(&wire::decode(&bytes).expect("our own frame decodes"))
        .expect("a re-encoded valid request validates");
    assert_eq!(again.head, obs.head);
    assert_eq!(again.left_wrist, obs.left_wrist);
    assert_eq!(again.right_wrist, obs.right_wrist);
    assert_eq!(again.prompt, obs.prompt);
    assert_eq!(again.eef_pose.is_some(), obs.eef_pose.is_some());
    assert_eq!(again.return_wrist3d, obs.return_wrist3d);
    assert_eq!(again.prev_actions, obs.prev_actions);
    assert_eq!(again.delay, obs.delay);
    if obs.prev_actions.is_some() {
        assert_eq!(again.inpaint, obs.inpaint);
    }
});
