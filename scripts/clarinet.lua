-- The clarinet case study of Peinado et al., "Towards Configurable Motion Capture with Prioritized
-- Inverse Kinematics", in Lua: the same constraints, ranking and goal expressions as clarinet.rhai
-- (read that file for the explanation of each choice); both produce the same postures bit for bit.

local feet = require("lib/feet")
local p = primo

-- 1. Feet.
feet.fix_feet(1)

-- 2. Hands on the instrument and head orientation: goal expressions over the instrument's two
--    markers, evaluated by primo every frame (clarinet_callback.lua computes them in on_frame).
local top = p.sensor("CLAR_TOP")
local bell = p.sensor("CLAR_BELL")
local d = bell - top
local yaw = math.atan(-d.x, d.y)
local turn = p.quat_axis_angle(p.vec3(0.0, 0.0, 1.0), yaw)
local lhand = top + d * 0.30 + p.rotate(turn, p.vec3(-0.045, -0.05, 0.0))
local rhand = top + d * 0.58 + p.rotate(turn, p.vec3(0.045, -0.05, 0.0))
local tilt = math.atan(math.sqrt(d.x * d.x + d.y * d.y), -d.z)
local pitch_down = p.rad(70.0) - tilt
local head = turn * p.quat_axis_angle(p.vec3(1.0, 0.0, 0.0), -pitch_down)
p.position("l_wrist", { name = "lhand", priority = 2, goal = lhand, goal_ramp = 0.2 })
p.position("r_wrist", { name = "rhand", priority = 2, goal = rhand, goal_ramp = 0.2 })
p.orientation("skullbase", { name = "head_orientation", priority = 2, tolerance = 0.01, goal = head, goal_ramp = 0.2 })

-- 3. Balance.
local support = { "l_heel", "r_heel", "l_toe_tip", "r_toe_tip" }
if not p.has_joint("l_heel") then
  support = { "l_ankle", "r_ankle", "l_metatarsophalangeal", "r_metatarsophalangeal" }
end
p.center_of_mass(support, { name = "balance", priority = 3, margin = 0.02 })

-- 4. Body markers (offsets and playing posture for the default humanoid; joint centres and the
-- neutral pose on other skeletons, as in clarinet.rhai).
local humanoid = p.has_joint("l_heel") and p.joint_dofs("l_elbow") == 2
local function offset(x, y, z)
  if humanoid then return p.vec3(x, y, z) else return p.vec3(0.0, 0.0, 0.0) end
end
p.position("skullbase", { name = "head", priority = 4, offset = offset(0.075, 0.03, 0.06), goal = p.sensor("HEAD"), ramp = 0.2, tolerance = 0.002 })
p.position("r_shoulder", { name = "shoulder", priority = 4, offset = offset(0.0, 0.0, 0.04), goal = p.sensor("RSHO"), ramp = 0.2, tolerance = 0.002 })
p.position("r_hip", { name = "hip", priority = 4, offset = offset(0.06, 0.0, 0.0), goal = p.sensor("RHIP"), ramp = 0.2, tolerance = 0.002 })
p.position("r_knee", { name = "knee", priority = 4, offset = offset(0.05, 0.0, 0.0), goal = p.sensor("RKNE"), ramp = 0.2, tolerance = 0.002 })

-- Optional: with a pose prior of playing motion (primo run --prior FILE, docs/prior.md), uncomment
-- to fill the unsensed left side from it, below every marker:
-- p.prior({})

-- Below all: the playing posture.
if humanoid then
  p.posture({
    l_knee = { p.rad(-12.0) }, r_knee = { p.rad(-12.0) },
    l_hip = { p.rad(6.0), 0.0, 0.0 }, r_hip = { p.rad(6.0), 0.0, 0.0 },
    l_shoulder = { p.rad(30.0), p.rad(17.0), 0.0 }, r_shoulder = { p.rad(30.0), p.rad(-17.0), 0.0 },
    l_elbow = { p.rad(90.0), 0.0 }, r_elbow = { p.rad(90.0), 0.0 },
  }, 0.05)
else
  p.posture("neutral", 0.05)
end

function on_sensor_lost(name)
  p.log("marker " .. name .. " lost")
end

function on_sensor_found(name)
  p.log("marker " .. name .. " back")
end
