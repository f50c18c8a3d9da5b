"""Drives `faceretarget live` from clients nobody here wrote: PyLiveLinkFace (PyPI) sends
Live Link Face packets and decodes the ones `live` sends back; python-osc (PyPI) parses the VMC
stream. Prints what was received as JSON, for cli/tests/live.rs to check.

usage: live_clients.py LIVE_PORT LIVELINK_BACK_PORT VMC_BACK_PORT FRAMES
"""

import json
import socket
import sys

from pylivelinkface import FaceBlendShape, PyLiveLinkFace
from pythonosc.osc_packet import OscPacket


def main():
    live_port, livelink_port, vmc_port, frames = (int(a) for a in sys.argv[1:5])
    livelink_in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    livelink_in.bind(("127.0.0.1", livelink_port))
    livelink_in.settimeout(20)
    vmc_in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vmc_in.bind(("127.0.0.1", vmc_port))
    vmc_in.settimeout(20)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # A 36-character id, the only length PyLiveLinkFace reads back.
    face = PyLiveLinkFace(name="python", uuid="12345678-1234-1234-1234-123456789abc", fps=60)
    received = []
    for f in range(frames):
        t = f / max(frames - 1, 1)
        face.set_blendshape(FaceBlendShape.JawOpen, 0.8 * t, no_filter=True)
        face.set_blendshape(FaceBlendShape.EyeBlinkLeft, 1.0 - t, no_filter=True)
        face.set_blendshape(FaceBlendShape.BrowInnerUp, 0.5 * t, no_filter=True)
        face.set_blendshape(FaceBlendShape.HeadYaw, 0.3 * t, no_filter=True)
        out.sendto(face.encode(), ("127.0.0.1", live_port))
        ok, back = PyLiveLinkFace.decode(livelink_in.recv(65536))
        if not ok:
            raise SystemExit(f"frame {f}: PyLiveLinkFace found no face in what live sent")
        packet = OscPacket(vmc_in.recv(65536))
        messages = [(m.message.address, list(m.message.params)) for m in packet.messages]
        received.append(
            {
                "sent": list(face._blend_shapes),
                "livelink": {
                    "name": back.name,
                    "fps": back.fps,
                    "values": list(back._blend_shapes),
                },
                "vmc": messages,
            }
        )
    print(json.dumps(received))


if __name__ == "__main__":
    main()
