// The clarinet recipe (clarinet.rhai) with its hand and head goals computed in on_frame instead of
// declared as expressions: the same postures bit for bit, at the cost of running the callback every
// frame. It shows the callback form, which any goal that needs a decision per frame takes, and
// `cargo bench --bench callbacks` measures it.
//
// The clarinet case study of Peinado et al., "Towards Configurable Motion Capture with Prioritized
// Inverse Kinematics": a clarinettist recorded with six markers, all on one side of the body or on
// the instrument, reconstructed by nine constraints in four priority levels plus a posture attraction.
//
// Markers (recordings/clarinet_synthetic.c3d): CLAR_TOP and CLAR_BELL on the two ends of the
// instrument; HEAD (right temple), RSHO (right acromion), RHIP (right greater trochanter) and RKNE
// (right lateral knee). Skeleton: the default humanoid (+Z up, +Y forward, +X to the right).
//
// The ranking, highest first:
//   1. both feet stay where they are: a standing performer does not slide;
//   2. both hands on the instrument, and the head at 160 degrees to it in the sagittal plane: what the
//      music requires (the mouthpiece is in the mouth and the fingers on the keys);
//   3. the centre of mass over the feet: balance;
//   4. the body markers (head, right shoulder, hip and knee): where the performer actually is;
//   then, below everything, an attraction to a playing posture (knees slightly flexed, arms away from
//   the torso) that fills in what no sensor sees, such as the whole left side.

import "lib/feet" as feet;

// 1. Feet (named "lfoot" and "rfoot" by the shared library).
feet::fix_feet(1);

// 2. Hands and head orientation. Their goals are computed from the instrument in on_frame; while a
//    clarinet marker is occluded they keep their last values, and when it returns the new goals slide
//    in over 0.2 s (goal_ramp) instead of jumping.
position("l_wrist", #{ name: "lhand", priority: 2, goal_ramp: 0.2 });
position("r_wrist", #{ name: "rhand", priority: 2, goal_ramp: 0.2 });
orientation("skullbase", #{ name: "head_orientation", priority: 2, tolerance: 0.01, goal_ramp: 0.2 });

// 3. Balance: the centre of mass over the support polygon of the feet, 2 cm inside its edge: heels
//    and toe tips on the default humanoid; on imported skeletons, which have no heel joint (CMU, game
//    rigs), the ankles and the balls of the feet.
let support = if has_joint("l_heel") {
    ["l_heel", "r_heel", "l_toe_tip", "r_toe_tip"]
} else {
    ["l_ankle", "r_ankle", "l_metatarsophalangeal", "r_metatarsophalangeal"]
};
center_of_mass(support, #{ name: "balance", priority: 3, margin: 0.02 });

// 4. Body markers, each at its offset on the segment that carries it, following its sensor. A
//    constraint whose marker is occluded fades out over 0.2 s and back in when the marker returns.
//    Tolerance 2 mm: about twice the markers' noise, below which chasing the goal is chasing noise.
//    The offsets and the playing posture below are written in the default humanoid's joint frames
//    and degrees of freedom. On another skeleton (imported, reached through the H-Anim aliases) the
//    markers are taken at the joint centres and the attraction goes to that skeleton's neutral pose:
//    run `primo calibrate` to measure real offsets for it.
let humanoid = has_joint("l_heel") && joint_dofs("l_elbow") == 2;
let head_offset = if humanoid { vec3(0.075, 0.03, 0.06) } else { vec3(0.0, 0.0, 0.0) };
let shoulder_offset = if humanoid { vec3(0.0, 0.0, 0.04) } else { vec3(0.0, 0.0, 0.0) };
let hip_offset = if humanoid { vec3(0.06, 0.0, 0.0) } else { vec3(0.0, 0.0, 0.0) };
let knee_offset = if humanoid { vec3(0.05, 0.0, 0.0) } else { vec3(0.0, 0.0, 0.0) };
position("skullbase", #{ name: "head", priority: 4, offset: head_offset, goal: sensor("HEAD"), ramp: 0.2, tolerance: 0.002 });
position("r_shoulder", #{ name: "shoulder", priority: 4, offset: shoulder_offset, goal: sensor("RSHO"), ramp: 0.2, tolerance: 0.002 });
position("r_hip", #{ name: "hip", priority: 4, offset: hip_offset, goal: sensor("RHIP"), ramp: 0.2, tolerance: 0.002 });
position("r_knee", #{ name: "knee", priority: 4, offset: knee_offset, goal: sensor("RKNE"), ramp: 0.2, tolerance: 0.002 });

// Optional: with a pose prior of playing motion (primo run --prior FILE, docs/prior.md), uncomment
// to fill the unsensed left side from it, below every marker:
// prior(#{});

// Below all: the playing posture. Signs of the humanoid: +x rotation swings a hanging segment
// forward, knee flexion is negative, +y rotation swings to the performer's left.
if humanoid {
    posture(#{
        l_knee: [rad(-12.0)], r_knee: [rad(-12.0)],
        l_hip: [rad(6.0), 0.0, 0.0], r_hip: [rad(6.0), 0.0, 0.0],
        l_shoulder: [rad(30.0), rad(17.0), 0.0], r_shoulder: [rad(30.0), rad(-17.0), 0.0],
        l_elbow: [rad(90.0), 0.0], r_elbow: [rad(90.0), 0.0],
    }, 0.05);
} else {
    posture("neutral", 0.05);
}

// Every frame: the hands' and the head's goals from the instrument's two markers. When either marker
// is occluded the goals keep their last values.
fn on_frame(frame) {
    let top = frame.sensor("CLAR_TOP");
    let bell = frame.sensor("CLAR_BELL");
    if top == () || bell == () {
        return;
    }
    let d = bell - top;
    // Heading of the instrument about the vertical (+z turns the front, +y, towards the left, -x).
    let yaw = atan(-d.x, d.y);
    let turn = quat_axis_angle(vec3(0.0, 0.0, 1.0), yaw);
    // The wrists hold the instrument at 30 % and 58 % of its length, 4.5 cm to the side of its axis
    // and 5 cm towards the body (the left hand mirrored).
    set_goal(constraint("lhand"), top + d * 0.30 + rotate(turn, vec3(-0.045, -0.05, 0.0)));
    set_goal(constraint("rhand"), top + d * 0.58 + rotate(turn, vec3(0.045, -0.05, 0.0)));
    // The instrument's angle from the vertical, and the head pitched down by 70 degrees minus it: its
    // forward axis then makes 160 degrees with the instrument's axis (bell to mouthpiece).
    let tilt = atan(sqrt(d.x * d.x + d.y * d.y), -d.z);
    let pitch_down = rad(70.0) - tilt;
    set_goal(constraint("head_orientation"), turn * quat_axis_angle(vec3(1.0, 0.0, 0.0), -pitch_down));
}

fn on_sensor_lost(name) {
    log("marker " + name + " lost");
}

fn on_sensor_found(name) {
    log("marker " + name + " back");
}
