import sys

try:  # Ctrl-C at any moment, imports included: exit code 130, never a traceback
    from blendslam.cli import main

    code = main()
except KeyboardInterrupt:
    code = 130
sys.exit(code)
