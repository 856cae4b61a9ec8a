# Copyright 2017 Open Source Robotics Foundation, Inc.
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Run flake8 (ament_flake8 configuration, max line length 99) over the package.

In a fresh interpreter: flake8 forks worker processes, and a fork of a pytest process in which
earlier tests created rclpy nodes (DDS threads, handles) can crash in the child's garbage
collection and hang the pool.
"""

from pathlib import Path
import subprocess
import sys

import pytest

PACKAGE = Path(__file__).resolve().parent.parent
SCRIPT = ('import sys; from ament_flake8.main import main_with_errors; '
          'rc, errors = main_with_errors(argv=[]); print("\\n".join(errors)); sys.exit(rc)')


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    """Every Python file of the package passes flake8."""
    proc = subprocess.run([sys.executable, '-c', SCRIPT], cwd=PACKAGE, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f'flake8 errors:\n{proc.stdout}\n{proc.stderr}'
