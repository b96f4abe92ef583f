-- primo's own Lua, run in every recipe's state before the recipe (loaded by lua_host.rs with
-- include_str!): the sandbox wrappers, the Vec3 and Quat operators, the frame methods and the fast
-- paths. Its arguments are the Rust-made pieces it wires together; lua_host.rs's module docs say why
-- each piece is on the side it is.
local fatal, guard, fast, Vec3, Quat, Handle, Sensor, Expr, frame, primo, handle_methods = ...
local pack, unpack, error, type, rawget, select, tostring = table.pack, table.unpack, error, type, rawget, select, tostring
local raw_pcall, raw_xpcall, raw_setmetatable, getmetatable, math_type = pcall, xpcall, setmetatable, getmetatable, math.type
local co = coroutine
local raw_resume, raw_close = co.resume, co.close

-- Catching stops working once the instruction budget is spent.
local function check(r)
  if not r[1] and fatal() then error(r[2], 0) end
  return unpack(r, 1, r.n)
end
pcall = function(...) return check(pack(raw_pcall(...))) end
xpcall = function(...) return check(pack(raw_xpcall(...))) end
-- Errors of the wrapped C functions would name this chunk: check their arguments here.
co.resume = function(c, ...)
  if type(c) ~= "thread" then error("bad argument #1 to 'resume' (coroutine expected, got " .. type(c) .. ")", 2) end
  return check(pack(raw_resume(c, ...)))
end
co.close = function(c)
  if type(c) ~= "thread" then error("bad argument #1 to 'close' (coroutine expected, got " .. type(c) .. ")", 2) end
  return check(pack(raw_close(c)))
end
setmetatable = function(t, mt)
  if type(t) ~= "table" then error("bad argument #1 to 'setmetatable' (table expected, got " .. type(t) .. ")", 2) end
  if mt ~= nil and type(mt) ~= "table" then
    error("bad argument #2 to 'setmetatable' (nil or table expected, got " .. type(mt) .. "; protected metatables cannot be copied)", 2)
  end
  local current = getmetatable(t)
  if current ~= nil and type(current) ~= "table" then error("cannot change a protected metatable", 2) end
  if mt ~= nil and rawget(mt, "__gc") ~= nil then
    error("setmetatable: __gc finalizers are not allowed in recipes", 2)
  end
  return raw_setmetatable(t, mt)
end
local s = string
for _, name in ipairs({ "find", "match", "gmatch", "gsub" }) do
  local raw = s[name]
  s[name] = function(str, pattern, a3, a4, ...)
    guard(name, str, pattern, a3, a4)
    return raw(str, pattern, a3, a4, ...)
  end
end
math.randomseed(0)

-- Vectors and rotations.
local V, Q = "primo.Vec3", "primo.Quat"
local function vec3(x, y, z) return raw_setmetatable({ x = x, y = y, z = z }, Vec3) end
local function quat(w, x, y, z) return raw_setmetatable({ w = w, x = x, y = y, z = z }, Quat) end
local function what(v)
  local m = getmetatable(v)
  if m == V then return "a vec3" elseif m == Q then return "a quaternion" end
  return "a " .. type(v)
end
local function op_error(verb, a, b) error("cannot " .. verb .. " " .. what(a) .. " and " .. what(b), 3) end
-- Arithmetic with a sensor(name) value or an expression on either side builds an expression (in
-- Rust: lua_expr.rs); the vector operators below check for that only where they would fail.
local expr_op, SENSOR, EXPR = fast.expr_op, "primo.Sensor", "primo.Expr"
local function symbolic(v)
  local m = getmetatable(v)
  return m == SENSOR or m == EXPR
end
local rotate, qmul = fast.rotate, fast.qmul
local function mul(a, b)
  local ma, mb = getmetatable(a), getmetatable(b)
  if ma == V and type(b) == "number" then return vec3(a.x * b, a.y * b, a.z * b) end
  if mb == V and type(a) == "number" then return vec3(b.x * a, b.y * a, b.z * a) end
  if ma == Q and mb == V then return vec3(rotate(a.w, a.x, a.y, a.z, b.x, b.y, b.z)) end
  if ma == Q and mb == Q then return quat(qmul(a.w, a.x, a.y, a.z, b.w, b.x, b.y, b.z)) end
  if symbolic(a) or symbolic(b) then return expr_op("mul", a, b) end
  op_error("multiply", a, b)
end
Vec3.__metatable, Vec3.__name = V, V
Vec3.__add = function(a, b)
  if getmetatable(a) ~= V or getmetatable(b) ~= V then
    if symbolic(a) or symbolic(b) then return expr_op("add", a, b) end
    op_error("add", a, b)
  end
  return raw_setmetatable({ x = a.x + b.x, y = a.y + b.y, z = a.z + b.z }, Vec3)
end
Vec3.__sub = function(a, b)
  if getmetatable(a) ~= V or getmetatable(b) ~= V then
    if symbolic(a) or symbolic(b) then return expr_op("sub", a, b) end
    op_error("subtract", a, b)
  end
  return raw_setmetatable({ x = a.x - b.x, y = a.y - b.y, z = a.z - b.z }, Vec3)
end
Vec3.__mul = mul
Vec3.__div = function(a, b)
  if getmetatable(a) ~= V or type(b) ~= "number" then
    if symbolic(a) or symbolic(b) then return expr_op("div", a, b) end
    op_error("divide", a, b)
  end
  return vec3(a.x / b, a.y / b, a.z / b)
end
Vec3.__unm = function(a) return vec3(-a.x, -a.y, -a.z) end
Vec3.__eq = function(a, b)
  return getmetatable(a) == V and getmetatable(b) == V and a.x == b.x and a.y == b.y and a.z == b.z
end
Vec3.__tostring = function(a) return fast.fmt_vec3(a.x, a.y, a.z) end
Vec3.__index = function(_, k) error("a vec3 has no field '" .. tostring(k) .. "' (it has x, y, z)", 2) end
Vec3.__newindex = function(_, k) error("a vec3 has no field '" .. tostring(k) .. "' (it has x, y, z)", 2) end
Quat.__metatable, Quat.__name = Q, Q
Quat.__mul = mul
Quat.__eq = function(a, b)
  return getmetatable(a) == Q and getmetatable(b) == Q and a.w == b.w and a.x == b.x and a.y == b.y and a.z == b.z
end
Quat.__tostring = function(q) return fast.fmt_quat(q.w, q.x, q.y, q.z) end
Quat.__index = function(_, k) error("a quaternion has no field '" .. tostring(k) .. "' (it has w, x, y, z)", 2) end
Quat.__newindex = function() error("quaternions are read-only", 2) end
Sensor.__metatable, Sensor.__name = "primo.Sensor", "primo.Sensor"
Sensor.__tostring = function(v) return 'sensor("' .. rawget(v, "name") .. '")' end
Sensor.__newindex = function() error("sensor(...) values are read-only", 2) end
Expr.__metatable, Expr.__name = EXPR, EXPR
for _, op in ipairs({ "add", "sub", "mul", "div" }) do
  local f = function(a, b) return expr_op(op, a, b) end
  Sensor["__" .. op], Expr["__" .. op] = f, f
end
Sensor.__unm = function(a) return expr_op("unm", a) end
Expr.__unm = Sensor.__unm
-- `s.x`, `e.y`, `s.orientation` (the `name` of a sensor is a raw field and never comes here).
Sensor.__index = function(v, k) return expr_op("field", v, k) end
Expr.__index = Sensor.__index
Expr.__newindex = function() error("expressions are read-only", 2) end
Expr.__tostring = fast.expr_text
-- The math library on a sensor(name) value or an expression builds an expression too.
-- Fixed arities (these functions ignore further arguments) and numbers first: callbacks call
-- them every frame.
for _, name in ipairs({ "sqrt", "sin", "cos", "tan", "asin", "acos", "abs" }) do
  local raw = math[name]
  math[name] = function(x)
    if type(x) == "number" or not symbolic(x) then return raw(x) end
    return expr_op(name, x)
  end
end
local raw_atan = math.atan
math.atan = function(y, x)
  if type(y) == "number" and (x == nil or type(x) == "number") then return raw_atan(y, x) end
  if symbolic(y) or symbolic(x) then return expr_op("atan", y, x) end
  return raw_atan(y, x)
end

local raw_vec3 = primo.vec3
-- Hot: three C calls at most on the usual path (floats); integers become floats like in Rhai.
primo.vec3 = function(x, y, z, extra)
  if extra == nil and math_type(x) == "float" and math_type(y) == "float" and math_type(z) == "float" then
    return raw_setmetatable({ x = x, y = y, z = z }, Vec3)
  end
  if extra == nil and type(x) == "number" and type(y) == "number" and type(z) == "number" then
    return raw_setmetatable({ x = x * 1.0, y = y * 1.0, z = z * 1.0 }, Vec3)
  end
  return raw_vec3(x, y, z, extra)
end

-- Goals every frame: plain numbers into Rust.
local raw_set_goal, goal_point, goal_rotation = primo.set_goal, fast.set_goal_point, fast.set_goal_rotation
primo.set_goal = function(h, v, ...)
  if select("#", ...) == 0 then
    local m = getmetatable(v)
    if m == V then return goal_point(h, v.x, v.y, v.z) end
    if m == Q then return goal_rotation(h, v.w, v.x, v.y, v.z) end
  end
  return raw_set_goal(h, v, ...)
end

-- Maths and lookups every frame: numbers (or the name) into Rust and back, no argument tables
-- converted. Each ends in the function the generic path calls (or, for rotate, the same q * v), so
-- the bits are the same; anything unusual (an integer angle, a zero axis, extra arguments, an
-- unknown name) takes the generic path, which raises the error.
local raw_rotate, raw_axis_angle, raw_rad, raw_constraint = primo.rotate, primo.quat_axis_angle, primo.rad, primo.constraint
local axis_angle, find_constraint, RAD_PER_DEG = fast.quat_axis_angle, fast.constraint, math.pi / 180.0
primo.rotate = function(q, v, ...)
  if select("#", ...) == 0 and getmetatable(q) == Q and getmetatable(v) == V then
    return vec3(rotate(q.w, q.x, q.y, q.z, v.x, v.y, v.z))
  end
  return raw_rotate(q, v, ...)
end
primo.quat_axis_angle = function(axis, angle, ...)
  if select("#", ...) == 0 and getmetatable(axis) == V and math_type(angle) == "float" then
    local w, x, y, z = axis_angle(axis.x, axis.y, axis.z, angle)
    if w ~= nil then return quat(w, x, y, z) end
  end
  return raw_axis_angle(axis, angle, ...)
end
primo.rad = function(degrees, ...)
  if select("#", ...) == 0 and math_type(degrees) == "float" then return degrees * RAD_PER_DEG end
  return raw_rad(degrees, ...)
end
primo.constraint = function(name, ...)
  if select("#", ...) == 0 and type(name) == "string" then
    local h = find_constraint(name)
    if h ~= nil then return h end
  end
  return raw_constraint(name, ...)
end

-- Handles: identity is the handle; methods are the constraint functions.
local methods = {}
for _, name in ipairs(handle_methods) do methods[name] = primo[name] end
local handle_id = fast.handle_id
Handle.__metatable, Handle.__name = "primo.Handle", "primo.Handle"
Handle.__index = function(h, k)
  if k == "id" then return handle_id(h) end
  local m = methods[k]
  if m ~= nil then return m end
  error("a constraint handle has no field '" .. tostring(k) .. "'", 2)
end
Handle.__newindex = function() error("constraint handles are read-only", 2) end
Handle.__tostring = function(h) return "constraint #" .. handle_id(h) end

-- The frame: frame.sensor(name) and frame:sensor(name) both work.
local fsensor, fhas, forientation = fast.sensor, fast.has, fast.orientation
frame.sensor = function(a, b)
  if a == frame then a = b end
  local x, y, z = fsensor(a)
  if x == nil then return nil end
  return vec3(x, y, z)
end
frame.has = function(a, b)
  if a == frame then a = b end
  return fhas(a)
end
frame.orientation = function(a, b)
  if a == frame then a = b end
  local w, x, y, z = forientation(a)
  if w == nil then return nil end
  return quat(w, x, y, z)
end
