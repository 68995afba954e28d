"""Generates the towline.v1 stubs from ../proto at build time, so the
Python client never drifts from the server's protocol."""

import os
import pathlib

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = pathlib.Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent / "proto"
PROTO = PROTO_ROOT / "towline" / "v1" / "towline.proto"


class BuildWithStubs(build_py):
    """`build_py`, then grpcio-tools' protoc over towline.proto into the build."""

    def run(self):
        super().run()
        from grpc_tools import protoc  # a build requirement

        out = pathlib.Path(self.build_lib)
        (out / "towline" / "v1").mkdir(parents=True, exist_ok=True)
        include = pathlib.Path(protoc.__file__).parent / "_proto"
        code = protoc.main(
            [
                "grpc_tools.protoc",
                f"-I{PROTO_ROOT}",
                f"-I{include}",
                f"--python_out={out}",
                f"--pyi_out={out}",
                f"--grpc_python_out={out}",
                str(PROTO),
            ]
        )
        if code != 0:
            raise SystemExit(f"protoc failed on {PROTO} (exit {code})")
        (out / "towline" / "v1" / "__init__.py").write_text('"""Generated towline.v1 messages and stubs."""\n')


if not PROTO.exists():
    raise SystemExit(f"{PROTO} not found: build the package from the towline repository (pip install ./python)")

os.chdir(HERE)
setup(cmdclass={"build_py": BuildWithStubs})
