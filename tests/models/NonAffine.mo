model NonAffine "A plant whose input enters quadratically: not control-affine"
  input Real u(unit = "1") "Input";
  Real x(start = 1, fixed = true) "State";
equation
  der(x) = -x + u ^ 2;
end NonAffine;
