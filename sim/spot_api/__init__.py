"""The simulated Spot behind the Spot API, for the unmodified SDK: the robot's rules
(`rules`: lease, E-Stop, power, commands, the door behaviour, in the robot's clock), the
gRPC services over them (`services`), the server that holds both (`server`), its TLS
(`tls`) and the same in a child process of its own (`process`)."""
