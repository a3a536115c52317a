"""Protobuf schemas of the recording (DESIGN §4.2), built in Python without protoc.

Each message is declared as a field list; :func:`build_file` turns the list into a
``FileDescriptorProto`` and :data:`MESSAGES` holds the generated classes. The serialised
``FileDescriptorSet`` of each schema (:func:`schema_data`) is what the MCAP file embeds, so any
protobuf-aware MCAP reader decodes the messages without this package.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "esc_testbed"
FILE_NAME = "esc_testbed/recording.proto"

_F = descriptor_pb2.FieldDescriptorProto
_TYPES = {
    "double": _F.TYPE_DOUBLE,
    "string": _F.TYPE_STRING,
    "uint32": _F.TYPE_UINT32,
    "bool": _F.TYPE_BOOL,
}

# (field name, type, repeated); field numbers follow the order, starting at 1. Append only.
FIELDS: dict[str, list[tuple[str, str, bool]]] = {
    "WalkerState": [
        ("time", "double", False),
        ("commanded_speed", "double", False),
        ("pelvis_x", "double", False),
        ("pelvis_z", "double", False),
        ("pelvis_pitch", "double", False),
        ("com_vx", "double", False),
        ("joint_names", "string", True),
        ("q", "double", True),
        ("qd", "double", True),
    ],
    "MuscleState": [
        ("time", "double", False),
        ("names", "string", True),
        ("excitation", "double", True),
        ("activation", "double", True),
        ("force", "double", True),
    ],
    "Emg": [
        ("time", "double", False),
        ("names", "string", True),
        ("envelope", "double", True),
    ],
    "JointTorques": [
        ("time", "double", False),
        ("joint_names", "string", True),
        ("muscle", "double", True),
        ("device", "double", True),
        ("reserve", "double", True),
        ("net", "double", True),
    ],
    "Contacts": [
        ("time", "double", False),
        ("names", "string", True),
        ("normal", "double", True),
        ("tangential", "double", True),
    ],
    "GaitEvent": [
        ("time", "double", False),
        ("leg", "string", False),
        ("kind", "string", False),
        ("stride", "uint32", False),
    ],
    "EscIteration": [
        ("time", "double", False),
        ("iteration", "uint32", False),
        ("parameter_names", "string", True),
        ("theta", "double", True),
        ("applied", "double", True),
        ("objective", "double", False),
        ("gradient", "double", True),
    ],
    "AnkleExoState": [
        ("time", "double", False),
        ("lever_length_m", "double", False),
        ("lever_command_m", "double", False),
        ("slider_moving", "bool", False),
        ("spring_force_n", "double", False),
        ("exo_torque_nm", "double", False),
        ("ankle_angle_rad", "double", False),
    ],
    # One gait cycle of the device leg (heel strike to heel strike) and its EMG areas
    # (paper 000 §II-E); topic /objective/<device>. `condition`: "esc", "fixed", "baseline" or
    # "no_spring"; `excluded`: the slider moved during the cycle (paper 000 §III-B drops those).
    "GaitCycleObjective": [
        ("time", "double", False),
        ("leg", "string", False),
        ("stride", "uint32", False),
        ("duration_s", "double", False),
        ("commanded_speed", "double", False),
        ("condition", "string", False),
        ("trial", "uint32", False),
        ("lever_length_m", "double", False),
        ("excluded", "bool", False),
        ("esc_iteration", "uint32", False),
        ("names", "string", True),
        ("areas", "double", True),
        ("emg_area", "double", False),
    ],
}


def build_file(fields: dict[str, list[tuple[str, str, bool]]] = FIELDS,
               name: str = FILE_NAME, package: str = PACKAGE) -> descriptor_pb2.FileDescriptorProto:
    """A proto3 ``FileDescriptorProto`` with one message per entry of ``fields``."""
    fdp = descriptor_pb2.FileDescriptorProto(name=name, package=package, syntax="proto3")
    for msg_name, msg_fields in fields.items():
        msg = fdp.message_type.add(name=msg_name)
        for number, (fname, ftype, repeated) in enumerate(msg_fields, start=1):
            msg.field.add(
                name=fname,
                number=number,
                type=_TYPES[ftype],
                label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL,
                json_name=_json_name(fname),
            )
    return fdp


def _json_name(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(part.capitalize() for part in rest)


FILE_PROTO = build_file()
_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(FILE_PROTO)

#: Generated message classes by short name, e.g. ``MESSAGES["WalkerState"]``.
MESSAGES = {
    name: message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))
    for name in FIELDS
}

WalkerState = MESSAGES["WalkerState"]
MuscleState = MESSAGES["MuscleState"]
Emg = MESSAGES["Emg"]
JointTorques = MESSAGES["JointTorques"]
Contacts = MESSAGES["Contacts"]
GaitEvent = MESSAGES["GaitEvent"]
EscIteration = MESSAGES["EscIteration"]
AnkleExoState = MESSAGES["AnkleExoState"]
GaitCycleObjective = MESSAGES["GaitCycleObjective"]


_DEFINED: dict[str, list[tuple[str, str, bool]]] = {}


def define_message(name: str, fields: list[tuple[str, str, bool]]) -> type:
    """A new ``esc_testbed.<name>`` message (e.g. another device's state), in its own file.

    ``fields`` as in :data:`FIELDS`; types double, string, uint32, bool. Write it with
    ``Recorder.write_message(topic, t, cls(...))``. Defining the same name twice with the same
    fields returns the same class.
    """
    full = f"{PACKAGE}.{name}"
    if name in MESSAGES:
        if (FIELDS.get(name) or _DEFINED.get(name)) == list(fields):
            return MESSAGES[name]
        raise ValueError(f"message {full} is already defined with other fields")
    fdp = build_file({name: fields}, name=f"esc_testbed/{name}.proto")
    _POOL.Add(fdp)
    _DEFINED[name] = list(fields)
    cls = MESSAGES[name] = message_factory.GetMessageClass(_POOL.FindMessageTypeByName(full))
    return cls


def file_descriptor_set(message_class: type) -> descriptor_pb2.FileDescriptorSet:
    """The message's file and all its dependencies, dependencies first."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds


def schema_data(message_class: type) -> bytes:
    """Serialised ``FileDescriptorSet``: the MCAP ``Schema.data`` for ``message_class``."""
    return file_descriptor_set(message_class).SerializeToString(deterministic=True)


__all__ = [
    "FIELDS", "FILE_PROTO", "MESSAGES", "PACKAGE", "build_file", "define_message",
    "file_descriptor_set",
    "schema_data", "WalkerState", "MuscleState", "Emg", "JointTorques", "Contacts",
    "GaitEvent", "EscIteration", "AnkleExoState", "GaitCycleObjective",
]
