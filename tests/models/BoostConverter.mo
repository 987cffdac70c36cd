model BoostConverter
  "Averaged boost converter, port-Hamiltonian, the duty cycle as input (test plant)"
  // x = (phi, q); H = phi^2/(2 L) + q^2/(2 C); g(x) = (q/C, -phi/L)'.  At u = 1 the
  // inductance cancels from f + g u: der(phi) = E, der(q) = -q/(R C).
  parameter Real E = 1 "Source voltage";
  parameter Real L(min = 0) = 1 "Inductance";
  parameter Real C(min = 0) = 1 "Capacitance";
  parameter Real R(min = 0) = 1 "Load resistance";
  parameter Real phi_start = 1 "Initial flux linkage";
  input Real u "Duty cycle";
  output Real phi(start = phi_start, fixed = true) "Inductor flux linkage";
  output Real q(start = 1, fixed = true) "Capacitor charge";
  output Real H "Stored energy";
equation
  H = phi ^ 2 / (2 * L) + q ^ 2 / (2 * C);
  der(phi) = -q / C + E + u * q / C;
  der(q) = phi / L - q / (R * C) - u * phi / L;
end BoostConverter;
