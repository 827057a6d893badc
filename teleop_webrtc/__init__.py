"""The media transport below the server and the clients: aiortc and aioice with the
changes this stack needs, the stereo video track, its encoders, the link's adaptation
and feedback, the audio track, ICE servers, the frame marker and the SCTP link."""
