model EngineOscillator
  "Damped, driven oscillator for the co-simulation engine tests (pyidapbc.engines)"
  // m der(v) = f - k x with f = u - c v: the output f feeds the input through directly,
  // so its value at t = 0 shows whether the input reached the FMU before initialization.
  // The state x is an output (like the Microactuator's states), v is a local (like the
  // DampedOscillator's); both have initial = "exact" start values that a master can set.
  parameter Real k(unit = "N/m") = 4 "Spring stiffness";
  parameter Real c(unit = "N.s/m") = 0.4 "Damping coefficient";
  parameter Real m(unit = "kg") = 1 "Mass";
  parameter Real omega0(unit = "rad/s") = sqrt(k / m) "Undamped angular frequency";
  input Real u(unit = "N") "Driving force";
  output Real x(start = 1, fixed = true, unit = "m") "Position";
  Real v(start = 0, fixed = true, unit = "m/s") "Velocity";
  output Real f(unit = "N") "Driving force minus damping force";
  Real e(unit = "J") "Mechanical energy";
equation
  der(x) = v;
  m * der(v) = f - k * x;
  f = u - c * v;
  e = m * v ^ 2 / 2 + k * x ^ 2 / 2;
  annotation (experiment(StopTime = 3, Interval = 0.01));
end EngineOscillator;
