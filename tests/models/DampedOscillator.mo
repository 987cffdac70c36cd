model DampedOscillator
  "Forced damped oscillator with an auxiliary spring force, a calculated parameter and time"
  parameter Real c(unit = "N/m") = 4 "Spring stiffness";
  parameter Real d(unit = "N.s/m") = 0.5 "Damping";
  parameter Real mass(unit = "kg") = 2 "Mass";
  parameter Real omega(unit = "rad/s") = sqrt(c / mass) "Natural angular frequency";
  input Real F(unit = "N") "External force";
  Real x(start = 1, fixed = true, unit = "m") "Position";
  Real v(start = 0, fixed = true, unit = "m/s") "Velocity";
  Real spring(unit = "N") "Spring force";
  output Real energy(unit = "J") "Mechanical energy";
equation
  spring = -c * x;
  der(x) = v;
  mass * der(v) = spring - d * v + F + 0.1 * sin(omega * time);
  energy = mass * v ^ 2 / 2 + c * x ^ 2 / 2;
  annotation (experiment(StopTime = 5, Interval = 0.01));
end DampedOscillator;
