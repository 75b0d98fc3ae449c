"""Control: PID, volts/duty mapping, hitch outputs (PWM over serial, J1939, CANopen)."""
