"""ssr-cl: a two-device OpenCL renderer with screen-space reflections.

The main device builds the G-buffer and the lighting, a second device runs the SSR ray march,
and explicit copies with events carry the data between their two contexts. Importing the
package makes no OpenCL call.
"""

__version__ = "0.1.0"
