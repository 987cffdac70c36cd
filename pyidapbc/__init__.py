"""pyidapbc: IDA-PBC controller design for Modelica plants compiled to standard FMUs."""

__version__ = "0.1.0"
