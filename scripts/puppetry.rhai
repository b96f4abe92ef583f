// Puppetry (Fig. 7 of Peinado et al.): one hand follows one sensor while the feet stay glued to the
// floor and the centre of mass stays over them; the rest of the body follows as the priorities allow.
// Sensor: "HAND" (any recording with a marker of that name; alias another with sensor_alias).

sensor_alias("HAND", "CLAR_BELL");   // so the bundled sample drives it; change to your marker

fix_position("l_ankle", #{ name: "lfoot", priority: 1 });
fix_position("r_ankle", #{ name: "rfoot", priority: 1 });
center_of_mass(["l_heel", "r_heel", "l_toe_tip", "r_toe_tip"], #{ name: "balance", priority: 2, margin: 0.03 });
position("r_wrist", #{ name: "hand", priority: 3, goal: sensor("HAND"), ramp: 0.2 });
posture("neutral", 0.05);
